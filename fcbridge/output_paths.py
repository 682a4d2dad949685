"""Where a command writes (a run folder, a sweep folder, a gains or summary file), checked before the work starts.

A path that cannot be written (a file where a folder should be, a parent that cannot be created, no write
permission) becomes one clear OutputPathError naming the option, instead of a traceback after the work is done.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["OutputPathError", "check_output_file", "prepare_output_dir"]


class OutputPathError(ValueError):
    """An output path that cannot be written; the message names it and says why."""


def prepare_output_dir(path: Path, what: str) -> None:
    """Create the folder `path` (and its parents) if needed and check it can be written into."""
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"cannot create {what} {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputPathError(f"cannot write into {what} {path}: permission denied")


def check_output_file(path: Path, what: str) -> None:
    """Check the file `path` can be written: not a folder, its folder created if needed and writable."""
    if path.is_dir():
        raise OutputPathError(f"{what} {path} is a folder, not a file")
    prepare_output_dir(path.parent, f"the folder of {what}")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputPathError(f"cannot write {what} {path}: permission denied")
