"""The stage-2 policy a config asks for (compensation = "online"): the problem, its backend, faults, the policy."""

from __future__ import annotations

import logging

import numpy as np

from fcbridge.config.control import CompensationConfig
from fcbridge.config.model import Config
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.faults import FaultInjectingSolver
from fcbridge.control.stage2.policy import CompensationPolicy, RegionCompensationPolicy, VerifiedFallbackPolicy
from fcbridge.control.stage2.problems.frozen_time import frozen_time_problem
from fcbridge.control.stage2.problems.region import RegionStage2Problem, region_stage2_problem
from fcbridge.control.stage2.problems.tracking import TrackingProblem, TrackingSettings, tracking_problem
from fcbridge.control.stage2.tracking_policy import TrackingCompensationPolicy
from fcbridge.gains import GainSet, lqr_design
from fcbridge.plant import PlantModel

__all__ = ["online_policy", "tracking_settings"]

_log = logging.getLogger(__name__)


def online_policy(config: Config, gains: GainSet, plant: PlantModel, budget: float | None) -> VerifiedFallbackPolicy:
    """The stage-2 policy of compensation = "online": inside the stage-1 region when the gains have one (decay or a
    tracking objective, compensation.objective), else the frozen-time problem; faults injected when configured."""
    c = config.compensation
    frac = config.certificate.tau_min_fraction
    region = gains.region
    if region is not None:
        # stage 2 inside the stage-1 region: sector LMI, level-set rows, ‖K + ΔK‖₂ ≤ k_max, box
        problem = region_stage2_problem(region, gains.K, c.delta, c.rho)
        if c.objective == "decay":
            solver = make_solver(problem, c.backend)
        else:
            tracking = _tracking_problem(config, plant, problem, frac * region.beta)
            solver = make_solver(tracking, c.backend)
    else:
        if c.objective != "decay":
            # the tracking objectives live on the region's constraint set: without one, the frozen-time problem
            _log.info("compensation.objective = %r needs a stage-1 region, these gains have none: decay", c.objective)
        # no region: the frozen-time problem, in the same gain budget ‖K + ΔK‖₂ ≤ design.k_max
        frozen = frozen_time_problem(gains.P, plant.n_inputs, c.delta, c.rho, K=gains.K, k_max=config.design.k_max)
        solver = make_solver(frozen, c.backend)
    if c.fault_rate > 0:
        solver = FaultInjectingSolver(
            solver,
            c.fault_rate,
            c.fault_kinds,
            np.random.default_rng(c.fault_seed),
            delta=c.delta,
            timeout_s=2e-3 * c.solve_budget_ms,
        )
    if region is not None and c.objective != "decay":
        return TrackingCompensationPolicy(solver, tracking, frac * region.beta, budget_s=budget)
    if region is not None:
        return RegionCompensationPolicy(solver, problem, frac * region.beta, budget_s=budget)
    return CompensationPolicy(solver, frozen, c.tau_min, budget_s=budget)


def tracking_settings(c: CompensationConfig, objective: str | None = None) -> TrackingSettings:
    """The error-dependent objective's settings of compensation's tracking_* keys (objective: c.objective unless
    given, for a caller that flies both tracking objectives)."""
    return TrackingSettings(
        objective=c.objective if objective is None else objective,
        step_s=c.tracking_step_s,
        horizon_s=c.tracking_horizon_s,
        horizon_steps=c.tracking_horizon_steps,
        rho_error=c.tracking_rho_error,
        trust_region=c.tracking_trust_region,
        tau_margin=c.tracking_tau_margin,
        input_weights=tuple(float(w) for w in c.tracking_input_weights),
    )


def _tracking_problem(config: Config, plant: PlantModel, base: RegionStage2Problem, tau_min: float) -> TrackingProblem:
    """The error-dependent objective of compensation.objective over the region problem ``base``: S and W are the
    Riccati solution and state weight of the [lqr] design (fcbridge.gains.lqr_design)."""
    settings = tracking_settings(config.compensation)
    lqr = lqr_design(config, plant)
    return tracking_problem(base, settings, lqr.S, lqr.Q, tau_min)
