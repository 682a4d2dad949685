"""The sweep's design cache: a run's gain set (stage 1 and its region) remembered by a content key of the inputs
that determine it, in memory within a worker and as files in the sweep's --out folder across workers and resumes.

The files are pickles, read back by an unpickler that builds only what a gain set is made of (GainSet,
SaturationRegion, numpy arrays and scalars): the --out folder is outside input, and a pickle that names any other
callable (os.system, …) is refused and the design recomputed, never run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
from pathlib import Path
from typing import Any

from fcbridge.config import Config
from fcbridge.gains import GainSet, resolve_gains

__all__ = ["CACHE_FOLDER", "design_key", "DesignCache"]

CACHE_FOLDER = "design-cache"
# the config sections and keys resolve_gains never reads: a key without them lets cases that differ only there
# share a design. Everything else is in the key, so a design is reused only for identical design inputs.
_IGNORED_SECTIONS = ("atmosphere", "actuation", "compensation", "autopilot")
_IGNORED_KEYS = {"scenario": ("seed", "duration_s"), "controller": ("compensation", "delta_k_fixed")}
# "file" reads a gains file whose bytes the config does not hold: never cached
_CACHED_KINDS = ("design", "paper", "decoupled", "lqr")
_FORMAT = 1
# the globals a cached GainSet's pickle names (numpy's are spelled per version); nothing else is ever loaded
_PICKLE_GLOBALS = {
    ("fcbridge.gains", "GainSet"),
    ("fcbridge.control.region.certificate", "SaturationRegion"),
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    *((m, n) for m in ("numpy._core.multiarray", "numpy.core.multiarray") for n in ("scalar", "_reconstruct")),
    *((m, "_frombuffer") for m in ("numpy._core.numeric", "numpy.core.numeric")),
}


class _GainSetUnpickler(pickle.Unpickler):
    """pickle.Unpickler that resolves only _PICKLE_GLOBALS."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _PICKLE_GLOBALS:
            raise pickle.UnpicklingError(f"{module}.{name} is not part of a cached gain set")
        return super().find_class(module, name)


def design_key(config: Config, kind: str) -> str:
    """sha256 over (kind, every config value resolve_gains can read) as canonical JSON: two runs with the same
    key get the same gain set; any change to a design input changes the key."""
    doc: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        if f.name in _IGNORED_SECTIONS:
            continue
        section = dataclasses.asdict(getattr(config, f.name))
        for k in _IGNORED_KEYS.get(f.name, ()):
            section.pop(k, None)
        doc[f.name] = section
    text = json.dumps({"format": _FORMAT, "kind": kind, "config": doc}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


class DesignCache:
    """resolve_gains(config, kind), remembered by design_key: in memory, and (folder not None) as one pickle per
    key in `folder`. A file that cannot be read or is not a gain set is recomputed and rewritten; a folder that
    cannot be written (e.g. a remote Dask worker without the sweep's disk) is only read from. The files are the
    sweep's own output: the cache trusts --out as it trusts results.csv."""

    def __init__(self, folder: str | Path | None) -> None:
        self.folder = Path(folder) if folder is not None else None
        self._memory: dict[str, GainSet] = {}
        self.hits = self.misses = 0

    def gains(self, config: Config, kind: str) -> GainSet:
        if kind not in _CACHED_KINDS:
            return resolve_gains(config, kind)
        key = design_key(config, kind)
        found = self._memory.get(key) or self._load(key)
        if found is not None:
            self.hits += 1
            self._memory[key] = found
            return found
        self.misses += 1
        gains = resolve_gains(config, kind)
        self._memory[key] = gains
        self._store(key, gains)
        return gains

    def _path(self, key: str) -> Path | None:
        return None if self.folder is None else self.folder / f"{key}.pickle"

    def _load(self, key: str) -> GainSet | None:
        path = self._path(key)
        if path is None or not path.exists():
            return None
        try:
            with path.open("rb") as fh:
                doc = _GainSetUnpickler(fh).load()
        except Exception:  # a torn or foreign file: recompute it
            return None
        ok = isinstance(doc, dict) and doc.get("key") == key and isinstance(doc.get("gains"), GainSet)
        return doc["gains"] if ok else None

    def _store(self, key: str, gains: GainSet) -> None:
        path = self._path(key)
        if path is None:
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
            with tmp.open("wb") as fh:
                pickle.dump({"key": key, "gains": gains}, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)  # atomic: another worker reads the old file or the whole new one
        except OSError:
            return
