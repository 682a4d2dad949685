"""Which build of fcbridge wrote a sweep's --out folder, so that a resumed sweep never mixes two versions of the method.

A run id hashes the run's inputs, not the code that flew it: rows and cached designs from another build would be
resumed as if this build had computed them. The folder's build.json holds this build's identity: the source digest
(sha256 over the source files of the fcbridge and sim packages, by path relative to their package), the versions
of the libraries the numbers depend on, and whether the compiled stage-2 solvers load (without them the fast
backends fly Clarabel, whose answers differ within tolerance). A folder whose tables or design cache another build
wrote (or one from before build.json) is refused, as a table of another sweep is.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path

import fcbridge
import sim
from fcbridge.control.stage2.backends import native
from fcbridge.text_input import read_json_bounded
from sim.sweep.spec_types import SweepConfigError

__all__ = ["BUILD_FILE", "build_identity", "claim_out_folder", "source_digest"]

BUILD_FILE = "build.json"
_MAX_BUILD_FILE = 65536  # a build.json is a few hundred bytes
# what a sweep writes into --out besides build.json: a folder holding any of them has been written by some build
_SWEEP_OUTPUTS = ("results.csv", "calibration.csv", "calibration.json", "design-cache")
_SOURCE_SUFFIXES = (".py", ".c", ".h", ".toml")
# the libraries whose versions can change a run's numbers (solvers, BLAS through numpy, the flight model)
_LIBRARIES = ("numpy", "scipy", "cvxpy", "clarabel", "jsbsim", "pymavlink")


def source_digest(package_dirs: Iterable[Path]) -> str:
    """sha256 over (package name, path relative to the package, bytes) of every source file (.py .c .h .toml)
    under each package directory, in sorted order; compiled files and caches are left out."""
    h = hashlib.sha256()
    for root in sorted(Path(p) for p in package_dirs):
        files = sorted(
            f for f in root.rglob("*") if f.suffix in _SOURCE_SUFFIXES and "__pycache__" not in f.parts and f.is_file()
        )
        for f in files:
            rel = f"{root.name}/{f.relative_to(root).as_posix()}"
            data = f.read_bytes()
            h.update(f"{rel}\0{len(data)}\0".encode())
            h.update(data)
    return h.hexdigest()


def build_identity() -> dict[str, str]:
    """This build: the source digest of the installed fcbridge and sim packages, the library versions and the
    compiled solvers' state."""
    ident = {"source_digest": source_digest([Path(fcbridge.__file__).parent, Path(sim.__file__).parent])}
    for name in _LIBRARIES:
        try:
            ident[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            ident[name] = "not installed"
    for spec in (native.FROZEN_TIME_LIBRARY, native.REGION_LIBRARY, native.TRACKING_LIBRARY):
        try:
            native.load_native(spec)
            ident[spec.stem] = f"compiled, ABI {spec.version}"
        except native.FastSolverUnavailable:
            ident[spec.stem] = "unavailable (Clarabel flies it)"
    return ident


def _differences(found: Mapping[str, object], ident: Mapping[str, str]) -> list[str]:
    keys = sorted(set(found) | set(ident))
    return [
        f"{k} {found.get(k, 'absent')} here, {ident.get(k, 'absent')} now" for k in keys if found.get(k) != ident.get(k)
    ]


def claim_out_folder(out: Path, ident: Mapping[str, str]) -> None:
    """Make `out` this build's: write build.json into a folder with no sweep output yet; accept one whose
    build.json is this build's; raise SweepConfigError for one another build (or an unknown one) wrote."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / BUILD_FILE
    written = [name for name in _SWEEP_OUTPUTS if (out / name).exists()]
    if path.exists() or written:
        try:  # a device or a link to one is not read at all, a regular file at most _MAX_BUILD_FILE bytes
            found = read_json_bounded(path, _MAX_BUILD_FILE) if path.is_file() else None
        except (OSError, ValueError):
            found = None
        if not isinstance(found, dict):
            raise SweepConfigError(
                f"{out} holds {', '.join(written) or 'a build.json'} without a readable {BUILD_FILE}: which build of "
                "fcbridge wrote them is unknown, and resuming would mix its results with this build's; use another "
                "--out or delete them"
            )
        diff = _differences(found, ident)
        if diff:
            raise SweepConfigError(
                f"{out} was written by another build of fcbridge ({'; '.join(diff[:3])}): resuming would mix two "
                "versions of the method in one table; use another --out or delete it"
            )
        return
    tmp = path.with_name(BUILD_FILE + ".tmp")
    tmp.write_text(json.dumps(dict(ident), indent=1, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
