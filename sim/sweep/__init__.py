"""Monte Carlo sweeps: many (case, variant) closed-loop runs on a process pool or a Dask cluster, one CSV table, a report."""

#     python -m sim.sweep --config config/sweep.toml [--executor local|dask] [--scheduler tcp://HOST:PORT]
#                         [--workers N] [--out DIR] [--no-progress] [--no-plot]
#
# The sweep file (its schema is spelled out in config/sweep.toml) names a base scenario, fixed
# overrides [set], a grid [grid] and seeded uniform ranges [random] over config keys, the controller
# variants and the plant. A case is one grid point × one random draw; every variant flies every case
# with the same initial state, references and disturbance seed, so the variants are compared on
# paired inputs. A case's draws and its disturbance seed come from SeedSequence([sweep.seed, grid
# index, sample index]) and nothing else, so a result never depends on which worker ran it or when:
# the local and the Dask executor write identical tables.
#
# Each run is keyed by a run id hashed from everything that determines it (base scenario, plant,
# variant, overrides), so rerunning with the same --out skips the runs already in results.csv.
# A run id does not hash the code: --out/build.json names the build that wrote the folder (``build``: a digest
# of the fcbridge and sim sources, the libraries' versions), and another build's folder is refused, not resumed.
#
# Calibrated variants (sound_K+mean_dK, tuned_decoupled_PID, tuned_lqr_PI) are tuned first, on calibration cases drawn
# from the same distributions on a seed stream of their own (SeedSequence([calibration seed, tag, grid
# index, sample index])): the spec refuses a file whose calibration and evaluation disturbance seeds meet.
# Calibration runs go through the same executor into calibration.csv (resumable like results.csv); the
# calibrated overrides (calibration.json) join the evaluation runs' overrides, and so their run ids.
# A file with [[part]] holds several studies (e.g. kinematic and JSBSim); results.csv then has a part column.
# Each study draws its cases from a stream of its own ([seed, tag, part, grid index, sample]); one that flies
# another's cases on purpose says `same_cases_as`, and the report pools only studies with cases of their own.
# A worker flies a case's variants together and remembers each design (stage 1 and region) by a content key
# of its inputs, in memory and in --out/design-cache, so a resumed sweep designs nothing twice.
#
# The modules, in the order a sweep meets them: ``spec`` (the sweep file → SweepSpec, the types of
# ``spec_types`` and the base digest of ``digest``), ``seeds`` (the case seed streams), ``plan`` (cases,
# RunSpec, the table's columns), ``calibrate`` (the calibration runs and the overrides they yield),
# ``executors`` (run_one, the local pool and Dask), ``table`` (results.csv cells, resume, the atomic rewrite),
# ``design_cache`` and ``schedule`` (what a worker uses), ``build`` (whose --out folder it is), ``report`` (summary.md; its paired sections are
# ``report_paired``'s, their statistics ``stats``'), ``plots`` (boxplots.png, cdfs.png,
# paired.png; ``columns`` holds what both read of results.csv), ``run`` (run_sweep, which ties them together)
# and ``cli`` (main; ``__main__`` runs it).

from sim.closed_loop import VARIANTS, Variant
from sim.sweep.calibrate import CalibrationError, CalibrationRun, plan_calibration
from sim.sweep.cli import main
from sim.sweep.executors import EXECUTOR_ERROR, RunDiverged, run_one
from sim.sweep.plan import (
    METRIC_COLUMNS,
    RUN_COLUMNS,
    SCENARIO_INPUTS,
    SIGNALS,
    Case,
    RunSpec,
    plan_cases,
    plan_runs,
    table_columns,
)
from sim.sweep.report import SweepOutcome, write_report
from sim.sweep.run import CalibrationOutcome, run_calibration, run_sweep
from sim.sweep.spec import DEFAULT_VARIANTS, load_sweep
from sim.sweep.spec_types import CalibrationSpec, SweepConfigError, SweepPart, SweepSpec

__all__ = [
    "SweepConfigError",
    "CalibrationError",
    "Variant",
    "VARIANTS",
    "SweepSpec",
    "SweepPart",
    "CalibrationSpec",
    "Case",
    "RunSpec",
    "CalibrationRun",
    "SweepOutcome",
    "CalibrationOutcome",
    "load_sweep",
    "plan_cases",
    "plan_runs",
    "plan_calibration",
    "table_columns",
    "run_one",
    "run_calibration",
    "run_sweep",
    "write_report",
    "main",
    "DEFAULT_VARIANTS",
    "SIGNALS",
    "SCENARIO_INPUTS",
    "METRIC_COLUMNS",
    "RUN_COLUMNS",
    "EXECUTOR_ERROR",
    "RunDiverged",
]
