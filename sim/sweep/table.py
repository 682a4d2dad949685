"""results.csv (and calibration.csv): one cell per value (exact floats), the rows a resumed sweep finds, the atomic rewrite."""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from sim.sweep.executors import EXECUTOR_ERROR
from sim.sweep.spec_types import SweepConfigError

__all__ = ["_cell", "_read_table", "_write_table"]  # package-internal: run.py and report.py


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # round-trips exactly: the table is the result, not a rounded view of it
    return str(v)


def _read_table(path: Path, header: list[str], plan_ids: set[str]) -> dict[str, dict[str, str]]:
    """Rows already in results.csv, keyed by run id (a line cut short by a kill is dropped). A path that is not a
    regular file (a device would be read without end) or not CSV text is refused, as a foreign table is."""
    if not path.exists():
        return {}
    if not path.is_file():
        raise SweepConfigError(f"{path} is not a regular file; use another --out or delete it")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            first = next(reader, None)
            if first is None:
                return {}
            if first != header:
                raise SweepConfigError(
                    f"{path} was written by a different sweep (its columns differ); use another --out or delete it"
                )
            at = header.index("run_id")
            rows = {r[at]: dict(zip(header, r)) for r in reader if len(r) == len(header)}
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SweepConfigError(f"{path} is not a CSV table ({exc}); use another --out or delete it") from None
    stale = set(rows) - plan_ids
    if stale:
        raise SweepConfigError(
            f"{path} holds {len(stale)} runs that are not in this sweep (was the sweep file "
            "changed?); use another --out or delete it"
        )
    return {k: v for k, v in rows.items() if not v["error"].startswith(EXECUTOR_ERROR)}


def _write_table(path: Path, header: list[str], rows: Iterable[dict[str, str]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows([r.get(c, "") for c in header] for r in rows)
    os.replace(tmp, path)
