"""Text files from outside (scenarios, sweep files, gains files, run folders, passphrases) read with a size bound.

A path can name a device that never ends (/dev/zero, a FIFO fed forever) or a file no input of ours is; read
whole, it hangs the command or exhausts memory. ``read_text_bounded`` reads at most ``max_bytes`` + 1 bytes and
refuses the file if there were more.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = [
    "MAX_JSON_BYTES",
    "MAX_PASSPHRASE_BYTES",
    "MAX_TOML_BYTES",
    "InputTooLargeError",
    "read_json_bounded",
    "read_text_bounded",
]

MAX_TOML_BYTES = 4 << 20  # a scenario or sweep file: a few kB
MAX_JSON_BYTES = 16 << 20  # a gains file, a run folder's design.json or summary.json: tens of kB
MAX_PASSPHRASE_BYTES = 4096  # MAVLink signing's passphrase: one line


class InputTooLargeError(ValueError):
    """A file larger than the bound for its kind; the message names it and the bound."""


def read_text_bounded(path: str | Path, max_bytes: int) -> str:
    """The UTF-8 text of `path`; raises OSError, UnicodeDecodeError, or InputTooLargeError past `max_bytes`."""
    with open(path, "rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise InputTooLargeError(f"{path} is larger than {max_bytes} bytes")
    return data.decode("utf-8")


def read_json_bounded(path: str | Path, max_bytes: int = MAX_JSON_BYTES) -> Any:
    """The JSON document in `path`, read with ``read_text_bounded``; raises OSError, or ValueError naming `path` and
    why it is not one: too large, not UTF-8 JSON text, nested too deeply for the parser (json recurses), or an
    integer past Python's 4300-digit limit (int() refuses it with a plain ValueError)."""
    try:
        return json.loads(read_text_bounded(path, max_bytes))
    except InputTooLargeError:
        raise
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not JSON text: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path} nests too deeply") from None
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
