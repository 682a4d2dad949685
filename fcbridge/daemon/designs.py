"""The designs a flying daemon asks for, off its control loop: a saturation region for gains flown without one, and
the stage-1 redesign a new gain bound asks for.

A design costs 0.3–1 s of SDPs, thirty to a hundred control periods. `BackgroundDesigns` runs one at a time in a
worker process (started at the first request, spawned: it shares nothing with the loop) while the daemon keeps
flying what it flies: the command line's daemons (`fcbridge daemon`, `fcbridge run`). `InlineDesigns` runs it in
the caller: the library default, where a change and its design are one step (the tests). Only the newest request
counts: one that arrives while a design runs waits, replacing any older waiting one, and the answer of a design
that a newer request overtook is dropped. The caller matches an outcome with its request by its ``generation``.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fcbridge.config import Config
from fcbridge.gains import GainSet, resolve_gains, with_region

__all__ = ["BackgroundDesigns", "DesignOutcome", "DesignRequest", "DesignRunner", "InlineDesigns", "run_design"]


@dataclass(frozen=True, slots=True)
class DesignRequest:
    """``kind`` "region": the region of ``gains`` (K and P kept) under ``config``; "stage1": the configured kind of
    gains designed anew under ``config`` (with its region). ``generation``: the caller's count of changes."""

    kind: str
    config: Config
    generation: int
    gains: GainSet | None = None


@dataclass(frozen=True, slots=True)
class DesignOutcome:
    """The gain set a request designed, or why there is none (``error``)."""

    request: DesignRequest
    gains: GainSet | None
    error: str | None = None


def run_design(request: DesignRequest) -> GainSet:
    """The design itself (pure: what the worker process runs)."""
    if request.kind == "region":
        if request.gains is None:
            raise ValueError("a region request needs the gains")
        return with_region(request.gains, request.config)
    if request.kind == "stage1":
        return resolve_gains(request.config, request.config.controller.gains)
    raise ValueError(f"unknown design kind {request.kind!r}")


def _outcome(request: DesignRequest, run: Any) -> DesignOutcome:
    try:
        gains = run()
    except Exception as exc:  # noqa: BLE001 - a design that fails leaves the daemon flying what it flies
        return DesignOutcome(request, None, f"{type(exc).__name__}: {exc}"[:120])
    if not (isinstance(gains, GainSet) and np.all(np.isfinite(gains.K))):
        return DesignOutcome(request, None, "the design returned no usable gains")
    return DesignOutcome(request, gains)


class DesignRunner(Protocol):
    def submit(self, request: DesignRequest) -> None: ...

    def poll(self) -> DesignOutcome | None: ...

    def close(self) -> None: ...


class InlineDesigns:
    """Runs each request at once, in the caller; ``poll`` hands the outcome over once."""

    def __init__(self) -> None:
        self._done: DesignOutcome | None = None

    def submit(self, request: DesignRequest) -> None:
        self._done = _outcome(request, lambda: run_design(request))

    def poll(self) -> DesignOutcome | None:
        done, self._done = self._done, None
        return done

    def close(self) -> None:
        self._done = None


def _quiet_worker() -> None:
    # Ctrl-C reaches the whole process group: the daemon stops its worker itself, without a traceback from it
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Failed:
    """The result of a request no worker took."""

    def __init__(self, reason: str) -> None:
        self._reason = reason

    def ready(self) -> bool:
        return True

    def get(self, timeout: float | None = None) -> Any:
        raise RuntimeError(self._reason)


class BackgroundDesigns:
    """One worker process, one design at a time; see the module docstring. ``close`` stops the worker."""

    def __init__(
        self, start_pool: Any = None, *, clock: Callable[[], float] = time.monotonic, timeout_s: float = 120.0
    ) -> None:
        # start_pool() -> an object with apply_async(fn, args), terminate(), join() (multiprocessing.Pool's)
        self._start_pool = start_pool or (
            lambda: multiprocessing.get_context("spawn").Pool(1, initializer=_quiet_worker)
        )
        # a worker that dies mid-design (killed, out of memory) never answers: give up on it after timeout_s
        self._clock, self._timeout_s = clock, timeout_s
        self._pool: Any = None
        self._running: tuple[DesignRequest, Any, float] | None = None
        self._waiting: DesignRequest | None = None

    def submit(self, request: DesignRequest) -> None:
        if self._running is None:
            self._start(request)
        else:
            self._waiting = request

    def _start(self, request: DesignRequest) -> None:
        try:
            if self._pool is None:
                self._pool = self._start_pool()
            result: Any = self._pool.apply_async(run_design, (request,))
        except Exception as exc:  # noqa: BLE001 - no worker (process limits, say): the request fails, the loop flies on
            result = _Failed(f"the design worker did not start: {exc}")
        self._running = (request, result, self._clock())

    def poll(self) -> DesignOutcome | None:
        """The newest request's outcome once it is done (None before, and for an overtaken design)."""
        if self._running is None:
            return None
        request, result, started = self._running
        if result.ready():
            outcome = _outcome(request, lambda: result.get(0))
        elif self._clock() - started > self._timeout_s:
            self._stop_pool()  # the next request starts a fresh worker
            outcome = DesignOutcome(request, None, f"no answer from the design worker in {self._timeout_s:g} s")
        else:
            return None
        self._running = None
        if self._waiting is not None:
            waiting, self._waiting = self._waiting, None
            self._start(waiting)
            return None
        return outcome

    @property
    def busy(self) -> bool:
        return self._running is not None

    def close(self) -> None:
        self._running = self._waiting = None
        self._stop_pool()

    def _stop_pool(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
