"""The one ctypes loader of the compiled stage-2 solvers (``_native/``), and what their backends share.

Why C loaded with ctypes (and not a CPython extension, cffi or numba): the libraries use no Python API, so
building them needs only a C compiler (no Python headers, no extra build or run dependency; numba would add a
large dependency and JIT time at daemon start-up), and setuptools builds them at ``pip install`` as *optional*
extensions. When a compiled library is missing (no compiler at install, an unusual platform) its backend says so
once and uses Clarabel instead, so installing never breaks; a solve the native code cannot finish is re-solved by
Clarabel in the same call, and counted.

The math layer imports no logging (tests/test_layers.py), so "says so" is a FastSolverFallbackWarning, issued
once per reason per process; ``logging.captureWarnings(True)`` in the application routes it to the log.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.machinery
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fcbridge.control.stage2.solution import SOLUTION_STATUSES, RawStage2Solution

__all__ = [
    "FROZEN_TIME_LIBRARY",
    "REGION_LIBRARY",
    "TRACKING_LIBRARY",
    "FastSolverFallbackWarning",
    "FastSolverUnavailable",
    "LibrarySpec",
    "NativeLibrary",
    "load_native",
    "resolve_failed_native",
    "warn_unavailable_once",
]

_NATIVE_DIR = Path(__file__).resolve().parent / "_native"


class FastSolverUnavailable(RuntimeError):
    """A compiled stage-2 solver cannot be used here (library missing or stale, or size unsupported)."""


class FastSolverFallbackWarning(RuntimeWarning):
    """A "fast" backend handed a problem, or all problems, to Clarabel."""


@dataclass(frozen=True, slots=True)
class LibrarySpec:
    """One compiled library: file stem, ABI version and its C functions.

    abi: the symbol returning the ABI version; functions: (attribute, symbol, argument codes, restype), one code
    per argument, "p" a pointer and "i" an int; counts: (attribute, symbol) of the int() getters.
    """

    stem: str
    version: int
    abi: str
    functions: tuple[tuple[str, str, str, Any], ...]
    counts: tuple[tuple[str, str], ...]


FROZEN_TIME_LIBRARY = LibrarySpec(
    "_fcb_stage2",
    2,
    "fcb_stage2_abi_version",
    (
        ("solve", "fcb_stage2_solve", "iippppppp", ctypes.c_int),
        ("work_size", "fcb_stage2_work_size", "ii", ctypes.c_long),
    ),
    (("n_options", "fcb_stage2_n_options"), ("n_info", "fcb_stage2_n_info")),
)
REGION_LIBRARY = LibrarySpec(
    "_fcb_stage2_region",
    2,
    "fcb_region_abi_version",
    (("solve", "fcb_region_solve", "ppppp", ctypes.c_int), ("data_size", "fcb_region_data_size", "p", ctypes.c_long)),
    (("n_options", "fcb_region_n_options"), ("n_info", "fcb_region_n_info"), ("n_dims", "fcb_region_n_dims")),
)
TRACKING_LIBRARY = LibrarySpec(
    "_fcb_stage2_tracking",
    4,
    "fcb_tracking_abi_version",
    (
        ("solve", "fcb_tracking_solve", "ppppp", ctypes.c_int),
        ("data_size", "fcb_tracking_data_size", "p", ctypes.c_long),
        ("horizon", "fcb_tracking_horizon", "pppp", ctypes.c_int),
    ),
    (("n_options", "fcb_tracking_n_options"), ("n_info", "fcb_tracking_n_info"), ("n_dims", "fcb_tracking_n_dims")),
)


class NativeLibrary:
    """A loaded shared library: its functions (``solve``, …) and counts (``n_options``, …) as attributes."""

    def __init__(self, spec: LibrarySpec, path: Path) -> None:
        try:
            lib = ctypes.CDLL(str(path))
            abi = int(getattr(lib, spec.abi)())
        except (OSError, AttributeError) as exc:
            raise FastSolverUnavailable(f"cannot load {path.name}: {exc}") from None
        if abi != spec.version:
            raise FastSolverUnavailable(
                f"{path.name} has ABI {abi}, this fcbridge expects {spec.version}: rebuild it (pip install -e .)"
            )
        code = {"p": ctypes.c_void_p, "i": ctypes.c_int}
        try:
            for attr, symbol, args, restype in spec.functions:
                fn = getattr(lib, symbol)
                fn.argtypes = [code[c] for c in args]
                fn.restype = restype
                setattr(self, attr, fn)
            for attr, symbol in spec.counts:
                setattr(self, attr, int(getattr(lib, symbol)()))
        except AttributeError as exc:
            raise FastSolverUnavailable(f"{path.name} lacks a function: {exc}; rebuild it (pip install -e .)") from None
        self.path = path
        self._lib = lib  # keeps the library mapped while solvers use its functions


@functools.cache
def _load_default(spec: LibrarySpec) -> NativeLibrary:
    # the name setuptools gives the built extension (…cpython-311-x86_64-linux-gnu.so, .pyd, …)
    found = [p for s in importlib.machinery.EXTENSION_SUFFIXES if (p := _NATIVE_DIR / f"{spec.stem}{s}").is_file()]
    if not found:
        raise FastSolverUnavailable(
            f"compiled solver {spec.stem}* not found in {_NATIVE_DIR} (built by "
            "`pip install -e .` with a C compiler present)"
        )
    return NativeLibrary(spec, found[0])


def load_native(spec: LibrarySpec, path: str | Path | None = None) -> NativeLibrary:
    """The compiled library of ``spec``: the one built next to this package by default, or the library at ``path``.

    Raises FastSolverUnavailable with the reason when it cannot be used.
    """
    if path is None:
        return _load_default(spec)
    p = Path(path)
    if not p.is_file():
        raise FastSolverUnavailable(f"compiled solver not found at {p}")
    return NativeLibrary(spec, p)


def resolve_failed_native(
    solver: Any, sol: RawStage2Solution, resolve: Callable[[], RawStage2Solution], what: str, stacklevel: int = 3
) -> RawStage2Solution:
    """The compiled solver's answer, or Clarabel's where it ended without a solution (iteration budget,
    rounding trouble: rare); the time and iterations of both count, solver.native_failures counts the cases
    and only the first one warns."""
    if sol.status in SOLUTION_STATUSES or sol.status == "invalid_input":
        return sol
    if solver.native_failures == 0:
        warnings.warn(
            f"{what} stage-2 solve ended {sol.status}; re-solved with Clarabel (further cases are "
            "counted in native_failures)",
            FastSolverFallbackWarning,
            stacklevel=stacklevel,
        )
    solver.native_failures += 1
    ref = resolve()
    return RawStage2Solution(
        ref.status, ref.delta_k, ref.tau, sol.solve_time_s + ref.solve_time_s, sol.iterations + ref.iterations
    )


@functools.cache
def warn_unavailable_once(what: str, reason: str) -> None:
    """Say once per (backend, reason) per process, whatever the warnings filters, that Clarabel is used instead."""
    warnings.warn(
        f"{what} backend 'fast' unavailable ({reason}); using Clarabel direct", FastSolverFallbackWarning, stacklevel=4
    )
