"""The designs a ground-station change asks for (fcbridge.daemon.designs): the newest request wins, a design that
fails leaves the controller as it flies, and gains flown without a region get one that fits the limits flown."""

import dataclasses

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import load_config
from fcbridge.control.region.design import region_checks
from fcbridge.control.region.envelope import envelope_vertices
from fcbridge.controller import region_fits_config
from fcbridge.daemon.designs import BackgroundDesigns, DesignRequest, InlineDesigns, run_design
from fcbridge.daemon.loop import ControllerDaemon
from fcbridge.gains import envelope_from_config, resolve_gains
from support.core_pair import fly_cores
from support.fakes import captured_daemon, gcs_param_set


class _Result:
    """An AsyncResult whose answer the test releases."""

    def __init__(self, fn, args):
        self._fn, self._args, self.released = fn, args, False

    def ready(self):
        return self.released

    def get(self, timeout=None):
        return self._fn(*self._args)


class _Pool:
    def __init__(self):
        self.results, self.terminated = [], False

    def apply_async(self, fn, args):
        self.results.append(_Result(fn, args))
        return self.results[-1]

    def terminate(self):
        self.terminated = True

    def join(self):
        pass


def _request(k_max: float, generation: int) -> DesignRequest:
    cfg = load_config(None, [f"design.k_max={k_max}"])
    return DesignRequest("stage1", cfg, generation)


def test_inline_designs_hand_each_outcome_over_once():
    d = InlineDesigns()
    d.submit(_request(4.5, 1))
    out = d.poll()
    assert out is not None and out.error is None and out.request.generation == 1
    assert np.linalg.norm(out.gains.K, 2) <= 4.5 * (1 + 1e-6)
    assert d.poll() is None


def test_the_newest_request_wins_and_an_overtaken_answer_is_dropped():
    pool = _Pool()
    d = BackgroundDesigns(start_pool=lambda: pool)
    d.submit(_request(4.5, 1))
    d.submit(_request(4.0, 2))  # waits
    d.submit(_request(3.5, 3))  # replaces the waiting one
    assert len(pool.results) == 1 and d.poll() is None  # the first is still running
    pool.results[0].released = True
    assert d.poll() is None and len(pool.results) == 2  # its answer dropped, the newest started
    pool.results[1].released = True
    out = d.poll()
    assert out.request.generation == 3 and np.linalg.norm(out.gains.K, 2) <= 3.5 * (1 + 1e-6)
    assert d.poll() is None and not d.busy
    d.close()
    assert pool.terminated


def test_a_failing_design_is_an_outcome_with_its_reason():
    pool = _Pool()
    d = BackgroundDesigns(start_pool=lambda: pool)
    d.submit(DesignRequest("region", load_config(None), 1))  # no gains: the design raises
    pool.results[0].released = True
    out = d.poll()
    assert out.gains is None and "needs the gains" in out.error


def test_a_worker_that_never_answers_is_given_up_and_replaced():
    pools, now = [], [0.0]

    def start():
        pools.append(_Pool())
        return pools[-1]

    d = BackgroundDesigns(start_pool=start, clock=lambda: now[0], timeout_s=60.0)
    d.submit(_request(4.5, 1))
    now[0] = 59.0
    assert d.poll() is None
    now[0] = 61.0
    out = d.poll()
    assert out.gains is None and "no answer" in out.error and pools[0].terminated
    d.submit(_request(4.0, 2))  # a fresh worker
    assert len(pools) == 2
    pools[1].results[0].released = True
    assert d.poll().request.generation == 2


def test_a_worker_that_cannot_start_fails_the_request_only():
    def start():
        raise OSError("no more processes")

    d = BackgroundDesigns(start_pool=start)
    d.submit(_request(4.5, 1))
    out = d.poll()
    assert out.gains is None and "did not start" in out.error and not d.busy


def _statustexts(daemon: ControllerDaemon) -> list[str]:
    """The STATUSTEXTs the daemon has sent so far."""
    rx = mavlink.MAVLink(None)
    return [m.text for d in daemon.link.sent for m in rx.parse_buffer(d) or [] if m.get_type() == "STATUSTEXT"]


def _holds_on_the_flown_envelope(daemon: ControllerDaemon) -> bool:
    c = daemon.controller
    vertices = envelope_vertices(envelope_from_config(daemon.config))
    return (
        region_fits_config(c.region, daemon.config) and region_checks(c.region, c.gains.K, vertices, c.region.beta)[0]
    )


def test_gains_a_ground_station_sets_fly_with_a_region_designed_for_them():
    d = captured_daemon()
    old = d.params.value("FCB_KP11")
    gcs_param_set(d, "FCB_KP11", old - 0.1)
    c = d.controller
    assert c.gains.K[0, 0] == pytest.approx(old - 0.1, abs=1e-6) and c.gains.source == "ground station"
    assert c.region is not None and _holds_on_the_flown_envelope(d)
    texts = _statustexts(d)
    assert any("designing a region" in t for t in texts) and any("region designed" in t for t in texts), texts


def test_a_tighter_roll_limit_gets_a_region_designed_for_it():
    d = captured_daemon()
    before = d.controller.region
    gcs_param_set(d, "FCB_ROLL_MAX", 45.0)
    assert d.config.limits.roll_max_deg == pytest.approx(45.0)
    # the region designed for 60° proves nothing where the clip now acts: the one flown is designed for 45°
    assert d.controller.region is not None and d.controller.region is not before
    assert _holds_on_the_flown_envelope(d)


def _from_vehicle(daemon: ControllerDaemon, msg) -> None:
    daemon.process_datagram(msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))


def test_an_autopilot_roll_limit_below_fcb_roll_max_becomes_the_controllers_and_a_wider_one_is_refused():
    # ArduPlane clips the roll target at its ROLL_LIMIT_DEG: a region designed for the daemon's 60° would certify a
    # saturation that is not flown
    d = captured_daemon(autopilot="ardupilot")
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 5, 4, 3)
    _from_vehicle(d, hb)
    _from_vehicle(d, mavlink.MAVLink_param_value_message(b"ROLL_LIMIT_DEG", 45.0, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0))
    assert d.config.limits.roll_max_deg == pytest.approx(45.0) and d.params.value("FCB_ROLL_MAX") == 45.0
    assert "FCB: FCB_ROLL_MAX 45: the autopilot clips there" in _statustexts(d)
    assert d.controller.region is not None and _holds_on_the_flown_envelope(d)  # designed for 45°
    gcs_param_set(d, "FCB_ROLL_MAX", 50.0)
    assert d.params.value("FCB_ROLL_MAX") == 45.0 and d.config.limits.roll_max_deg == pytest.approx(45.0)
    assert "FCB: FCB_ROLL_MAX rejected: roll clipped at 45" in _statustexts(d)
    gcs_param_set(d, "FCB_ROLL_MAX", 40.0)  # inside what is flown: taken
    assert d.config.limits.roll_max_deg == pytest.approx(40.0)


@pytest.mark.loopback
def test_the_controller_flying_an_autopilot_with_a_tighter_roll_limit_commands_and_certifies_within_it():
    core = fly_cores("ardupilot", duration_s=20.0, vehicle_params={"ROLL_LIMIT_DEG": 45.0}).daemon
    rec = core.path.recorder.arrays()
    assert core.config.limits.roll_max_deg == pytest.approx(45.0)
    roll = np.degrees(np.abs(rec["roll_cmd_rad"]))
    assert roll.max() <= 45.0 + 1e-9 and roll.max() > 44.0  # the course change saturates at the limit flown
    assert rec["certified_nominal"].any() and region_fits_config(core.flown.controller.region, core.config)


def test_an_autopilot_roll_limit_below_the_tables_range_takes_its_minimum_and_certifies_nothing():
    d = captured_daemon(autopilot="ardupilot")
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 5, 4, 3)
    _from_vehicle(d, hb)
    _from_vehicle(d, mavlink.MAVLink_param_value_message(b"LIM_ROLL_CD", 300.0, mavlink.MAV_PARAM_TYPE_INT16, 1, 0))
    assert d.params.value("FCB_ROLL_MAX") == 5.0  # FCB_ROLL_MAX's minimum, nearest to the 3° flown
    assert "FCB: roll clipped at 3 deg: below FCB_ROLL_MAX" in _statustexts(d)
    assert d.controller.region is None  # no region at such a limit: no tick is certified


def test_a_roll_limit_too_tight_for_any_region_is_told_with_its_reason():
    d = captured_daemon()
    gcs_param_set(d, "FCB_ROLL_MAX", 15.0)
    # the rate limit at 15° leaves nothing once the disturbance takes its share (fcbridge design says so too)
    assert d.config.limits.roll_max_deg == pytest.approx(15.0) and d.controller.region is None
    assert "FCB: no region (limits too tight): uncertified" in _statustexts(d)


def test_a_region_request_for_the_configured_gains_gives_their_region():
    cfg = load_config(None)
    gains = resolve_gains(cfg)
    out = run_design(DesignRequest("region", cfg, 0, dataclasses.replace(gains, region=None, region_vertices=None)))
    np.testing.assert_array_equal(out.region.P, gains.region.P)
    assert out.region.level == gains.region.level


def test_a_redesign_in_the_paper_mode_waits_for_the_sound_mode():
    d = captured_daemon()
    gcs_param_set(d, "FCB_MODE", 2)
    paper = d.controller.gains.K.copy()
    gcs_param_set(d, "FCB_KMAX", 4.5)
    np.testing.assert_array_equal(d.controller.gains.K, paper)  # the printed gains fly on
    gcs_param_set(d, "FCB_MODE", 0)
    K = d.controller.gains.K
    assert d.controller.gains.source.startswith("design") and np.linalg.norm(K, 2) <= 4.5 * (1 + 1e-6)


def test_each_design_flown_is_numbered_once_and_a_setting_set_back_flies_its_old_number(monkeypatch):
    d = captured_daemon()
    flown = d.core.flown
    assert flown.design_number == 0 and flown.design_number == 0  # asked again: the same design
    gcs_param_set(d, "FCB_RHO", 0.5)  # a new config, the same gains and region: a new design
    assert flown.design_number == 1 and flown.designs[1].config.compensation.rho == pytest.approx(0.5)
    gcs_param_set(d, "FCB_RHO", float(flown.designs[0].config.compensation.rho))
    assert flown.design_number == 0 and len(flown.designs) == 2
    # a ground station changing settings without end: the designs kept stop at the bound, later ticks say -1
    monkeypatch.setattr("fcbridge.daemon.flown_controller.MAX_KEPT_DESIGNS", 2)
    gcs_param_set(d, "FCB_RHO", 0.25)
    assert flown.design_number == -1 and len(flown.designs) == 2
