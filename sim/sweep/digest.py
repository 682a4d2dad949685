"""The base digest a sweep's run ids hash: a base scenario's effective TOML, stable as Config grows.

A run id (sim.sweep.plan.run_id) is a hash of everything that determines the run; the base scenario enters
it as this digest, so a sweep resumes from its results.csv only while the digest of its base stays the same.
"""

from __future__ import annotations

import dataclasses
import hashlib

from fcbridge.config import Config, config_to_toml

__all__ = ["base_digest"]

# The config keys the base digest (and so every run id) was first computed over. A key added to Config
# later enters the digest only when it differs from its default: a new key at its default flies as before,
# so adding one keeps every existing sweep's run ids, and its resume.
_FORMAT1_KEYS = frozenset(
    f"{section}.{key}"
    for section, keys in {
        "scenario": "duration_s dt_s seed airspeed_m_s course0_deg flight_path0_deg roll0_deg load_factor0 "
        "course_ref_deg flight_path_ref_deg disturbance_level",
        "limits": "roll_max_deg load_factor_min load_factor_max roll_rate_max_deg_s load_factor_rate_max_per_s",
        "design": "method k_max kappa alpha_max bisection_steps hinf_alpha eps_p eps_q",
        "compensation": "delta rho tau_min backend solve_budget_ms fault_rate fault_kinds fault_seed",
        "controller": "gains compensation gains_file",
        "paper": "kp ki delta_kp delta_ki",
        "baseline": "zeta omega_n",
        "certificate": "roll_max_deg flight_path_max_deg load_factor_min load_factor_max airspeed_min_m_s "
        "airspeed_max_m_s d_bar_rad_s beta_fraction tau_min_fraction bisection_steps",
        "autopilot": "telemetry_rate_hz min_telemetry_rate_hz stale_after_s reboot_jump_s thrust offboard_lead_s "
        "pitch_min_deg pitch_max_deg flight_path_gain incidence_time_constant_s max_lead_deg exit_mode",
    }.items()
    for key in keys.split()
)
_FORMAT1_SECTIONS = frozenset(k.split(".")[0] for k in _FORMAT1_KEYS)
# Keys that became optional (None: the profile's default) after format 1: digested with None as the value
# they defaulted to then, which the sweep's plants still fly for None (sim.plants.actuation)
_FORMAT1_UNSET = {"autopilot": {"flight_path_gain": 2.0, "pitch_time_constant_s": 0.5}}


def _as_format1(config: Config) -> Config:
    """The config with its unset optional keys at their format-1 defaults."""
    sections = {}
    for section, keys in _FORMAT1_UNSET.items():
        part = getattr(config, section)
        unset = {k: v for k, v in keys.items() if getattr(part, k) is None}
        if unset:
            sections[section] = dataclasses.replace(part, **unset)
    return dataclasses.replace(config, **sections) if sections else config


def base_digest(config: Config) -> str:
    """The digest of a base scenario that run ids hash: its effective TOML (config_to_toml), with a key added
    after format 1 left out where it is at its default, and a section added after it where all its keys are."""
    config, default = _as_format1(config), _as_format1(Config())
    blocks: list[tuple[str, list[str], int]] = []  # (section, lines, key lines kept)
    for line in config_to_toml(config).split("\n"):
        if line.startswith("[") and line.endswith("]"):
            blocks.append((line[1:-1], [line], 0))
            continue
        section, lines, kept = blocks[-1]
        if " = " in line:
            key = line.split(" = ", 1)[0]
            if f"{section}.{key}" not in _FORMAT1_KEYS and getattr(getattr(config, section), key) == getattr(
                getattr(default, section), key
            ):
                continue
            kept += 1
        lines.append(line)
        blocks[-1] = (section, lines, kept)
    text = "\n".join(line for section, lines, kept in blocks if kept or section in _FORMAT1_SECTIONS for line in lines)
    return hashlib.sha256(text.encode()).hexdigest()
