"""Tests for fcbridge.verify: a run folder rechecks from design.json and record.csv alone, and a folder whose
design.json was altered fails, naming what failed."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fcbridge.cli import main as cli_main
from fcbridge.config import ConfigError, load_config
from fcbridge.control.region.json_form import region_from_json
from fcbridge.verify import FLAGS, verify_run
from sim.run_offline import main as offline_main

# near trim with a disturbance inside the two-channel ISS envelope: the start lies outside E, E is entered
# after ≈ 2 s, and every flag is true on some ticks and false on others (400 ticks: an in-process test)
_NEAR_TRIM = [
    "scenario.disturbance_level=0.001",
    "certificate.d_bar_rad_s=[0.0009, 0.0009]",
    "scenario.course0_deg=12",
    "scenario.flight_path0_deg=3",
    "scenario.roll0_deg=0",
]


@pytest.fixture(scope="module")
def near_trim(tmp_path_factory):
    out = tmp_path_factory.mktemp("near_trim")
    args = ["--out", str(out), "--no-plot", "--duration", "4"]
    for s in _NEAR_TRIM:
        args += ["--set", s]
    assert offline_main(args) == 0
    return out


def _altered(src, dst, change):
    dst.mkdir()
    for name in ("record.csv", "design.json"):
        shutil.copy(src / name, dst / name)
    doc = json.loads((dst / "design.json").read_text())
    change(doc)
    (dst / "design.json").write_text(json.dumps(doc))
    return doc


def test_a_run_folder_rechecks_with_no_disagreement_for_any_flag(near_trim, capsys):
    rep = verify_run(near_trim)
    assert rep.ok and rep.failures == () and rep.ticks == 400
    for f in FLAGS:
        assert rep.disagreements[f] == 0 and rep.recorded[f] == rep.recomputed[f]
    # the disturbance-bound flag is exercised: true on some ticks, false on others
    assert 0 < rep.recorded["certified"] < rep.ticks
    assert cli_main(["verify", str(near_trim)]) == 0
    assert "verify: OK" in capsys.readouterr().out


def _scale_p(doc):
    doc["region"]["P"] = (1.01 * np.array(doc["region"]["P"])).tolist()


def _move_vertex(doc):
    doc["region"]["vertices"][3]["nz_sin_phi"] *= 0.9


def _perturb_g(doc):
    doc["region"]["G"] = (1.01 * np.array(doc["region"]["G"])).tolist()


def _raise_c(doc):
    doc["region"]["level"] *= 1.01


def _perturb_t(doc):
    doc["region"]["T"][1] *= 1.01


def _loosen_load_factor_rows(doc):
    """Every upper load-factor row (the rows with −1 on ξ₁) raised 10 %: then at the roll limit the rows allow an
    n_z above n_max, while every margin of E only grows."""
    vc = doc["region"]["value_constraints"]
    for j, row in enumerate(vc["rows"]):
        if row[1] == -1.0:
            vc["bounds"][j] *= 1.1


@pytest.mark.parametrize(
    ("change", "named"),
    [
        (_scale_p, "sector LMI"),
        (_move_vertex, "vertices"),
        (_perturb_g, "sector LMI"),
        (_raise_c, "value row"),
        (_perturb_t, "sector LMI"),
        (_loosen_load_factor_rows, "value rows"),
    ],
)
def test_an_altered_design_json_fails_verify_and_the_designs_own_check(near_trim, tmp_path, change, named, capsys):
    doc = _altered(near_trim, tmp_path / "altered", change)
    rep = verify_run(tmp_path / "altered")
    assert not rep.ok and any(f.startswith(named) for f in rep.failures), rep.failures
    assert cli_main(["verify", str(tmp_path / "altered")]) == 1
    assert f"FAILED: {named}" in capsys.readouterr().out
    if change in (_move_vertex, _loosen_load_factor_rows):
        # P, T, G, c are untouched, so the region itself still holds: the design's own check rebuilds the
        # vertices from the envelope (resolve_gains) and never flies a stored list; verify names the list (the
        # same for the value rows: the controller compares a stored region's rows with the envelope's own)
        return
    # the design's own re-check of a stored region refuses the same document
    with pytest.raises(ConfigError):
        region_from_json(doc["region"], np.array(doc["K"]), "design.json")


def test_a_flag_flipped_in_record_csv_is_a_named_disagreement(near_trim, tmp_path):
    dst = tmp_path / "flipped"
    _altered(near_trim, dst, lambda doc: None)
    lines = (dst / "record.csv").read_text().splitlines()
    col = lines[0].split(",").index("certified")
    row = lines[-1].split(",")
    row[col] = "0" if row[col] == "1" else "1"
    lines[-1] = ",".join(row)
    (dst / "record.csv").write_text("\n".join(lines) + "\n")
    rep = verify_run(dst)
    assert not rep.ok and rep.disagreements["certified"] == 1
    assert any(f.startswith("certified:") for f in rep.failures)


def test_an_unreadable_folder_exits_2(tmp_path):
    assert cli_main(["verify", str(tmp_path)]) == 2


@pytest.mark.loopback
def test_the_default_mavlink_run_folder_verifies_and_says_which_flag_holds(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "fcbridge.cli", "--sim", "kinematic", "--companion-port", "0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    design = json.loads((tmp_path / "design.json").read_text())
    # at the paper's L = 0.5 the two-channel ISS level exceeds c: nothing is certified with the disturbance
    assert not design["region"]["iss"]["inside_split"] and s["certified_fraction"] == 0.0
    assert 0.2 < s["certified_nominal_fraction"] < 0.95
    rep = verify_run(tmp_path)
    assert rep.ok and all(rep.disagreements[f] == 0 for f in FLAGS)
    assert rep.recorded["certified_nominal"] == round(s["certified_nominal_fraction"] * s["ticks"])


@pytest.mark.parametrize(
    "edit, named",
    [
        (lambda folder: (folder / "design.json").write_text("{not json"), "design.json is not JSON"),
        (lambda folder: _edit_design(folder, lambda d: d["region"].update(P=d["region"]["P"][:3])), "region.P has"),
        (lambda folder: _edit_design(folder, lambda d: d["region"].update(level=float("nan"))), "level is not finite"),
        (lambda folder: _append(folder / "record.csv", "1,2,3\n"), "record.csv line"),
        (lambda folder: (folder / "record.csv").write_bytes(b"t_s\xff\xfe\n"), "record.csv: not a CSV text file"),
        (lambda folder: (folder / "design.json").write_bytes(b'{"K": "\xff"}'), "design.json is not JSON text"),
        (lambda folder: (folder / "design.json").write_text("[" * 100_000 + "]" * 100_000), "nests too deeply"),
    ],
)
def test_a_damaged_run_folder_exits_2_naming_the_damage(near_trim, tmp_path, edit, named, capsys):
    dst = tmp_path / "damaged"
    shutil.copytree(near_trim, dst)
    edit(dst)
    assert cli_main(["verify", str(dst)]) == 2
    assert named in capsys.readouterr().err


def _append(path, text):
    with path.open("a") as fh:
        fh.write(text)


def _edit_design(folder, change):
    doc = json.loads((folder / "design.json").read_text())
    change(doc)
    (folder / "design.json").write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "edit, named",
    [
        (lambda f: _keep_rows(f / "record.csv", 0), "claims 400 ticks, record.csv has 0"),  # the header alone
        (lambda f: _keep_rows(f / "record.csv", 250), "claims 400 ticks, record.csv has 250"),
        (lambda f: _edit_summary(f, certified_nominal_fraction=0.99), "certified_nominal_fraction 0.99"),
        (lambda f: _edit_summary(f, first_certified_nominal_s=0.0), "first_certified_nominal_s 0.0"),
    ],
    ids=["no-rows", "rows-cut", "share-raised", "first-time-moved"],
)
def test_a_summary_the_record_does_not_bear_out_fails_verify(near_trim, tmp_path, edit, named, capsys):
    shutil.copytree(near_trim, tmp_path / "run")
    folder = tmp_path / "run"
    assert verify_run(folder).ok and verify_run(folder).summary_compared  # as written, every claim holds
    edit(folder)
    rep = verify_run(folder)
    assert not rep.ok and any(named in m for m in rep.failures), rep.failures
    assert cli_main(["verify", str(folder)]) == 1
    assert named in capsys.readouterr().out


def test_a_folder_without_summary_json_says_its_claims_were_not_compared(near_trim, tmp_path, capsys):
    shutil.copytree(near_trim, tmp_path / "run")
    (tmp_path / "run" / "summary.json").unlink()
    assert cli_main(["verify", str(tmp_path / "run")]) == 0
    assert "summary.json: absent" in capsys.readouterr().out


def _keep_rows(path, rows):
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    path.write_text("".join(lines[: 1 + rows]), encoding="utf-8")


def _edit_summary(folder, **claims):
    doc = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    assert all(k in doc for k in claims) and all(doc[k] != v for k, v in claims.items())
    doc.update(claims)
    (folder / "summary.json").write_text(json.dumps(doc), encoding="utf-8")


def _label_rows(path, first, number):
    """record.csv's design column set to `number` from data row `first` on."""
    lines = path.read_text(encoding="utf-8").splitlines()
    col = lines[0].split(",").index("design")
    for i in range(1 + first, len(lines)):
        row = lines[i].split(",")
        row[col] = repr(float(number))
        lines[i] = ",".join(row)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_each_tick_rechecks_against_the_design_its_record_row_names(near_trim, tmp_path):
    # a run whose settings changed in flight: the ticks from row 200 on flew design 1 (here the same region,
    # then the same region with P × 1.01); each tick is rechecked against its own design's file
    folder = tmp_path / "run"
    shutil.copytree(near_trim, folder)
    _label_rows(folder / "record.csv", 200, 1)
    shutil.copy(folder / "design.json", folder / "design-1.json")
    rep = verify_run(folder)
    assert rep.ok and rep.ticks == 400, rep.failures
    assert rep.design_files == ("design.json", "design-1.json")
    doc = json.loads((folder / "design-1.json").read_text())
    _scale_p(doc)
    (folder / "design-1.json").write_text(json.dumps(doc))
    rep = verify_run(folder)
    assert not rep.ok and any(m.startswith("design-1.json: ") for m in rep.failures), rep.failures
    assert any(m.startswith("v_lyap: ") for m in rep.failures), rep.failures  # the ticks of design 1 only
    assert verify_run(near_trim).ok  # design.json itself is untouched


def test_ticks_flown_with_a_design_the_run_did_not_keep_are_named_not_passed(near_trim, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(near_trim, folder)
    _label_rows(folder / "record.csv", 390, -1)
    rep = verify_run(folder)
    assert not rep.ok and any("10 ticks flown with a design the run did not keep" in m for m in rep.failures)
    assert len(rep.failures) == 1, rep.failures  # the summary's claims still match the whole record


@pytest.mark.parametrize(
    "number, named", [(1, "design-1.json"), (0.5, "design column"), (float("nan"), "design column")]
)
def test_a_design_number_without_its_file_exits_2_naming_it(near_trim, tmp_path, number, named, capsys):
    folder = tmp_path / "run"
    shutil.copytree(near_trim, folder)
    _label_rows(folder / "record.csv", 399, number)
    assert cli_main(["verify", str(folder)]) == 2
    assert named in capsys.readouterr().err


def test_a_folder_of_many_designs_spends_a_bounded_time_on_their_largest_d_bar(tmp_path):
    # largest_d_bar is a region design of its own per document: design.json always gets it, later designs only
    # while the budget lasts (a clock that says 4 s per call: the third document is past a 10 s budget)
    from fcbridge.controller import build_controller
    from fcbridge.gains import plant_from_config, resolve_gains
    from fcbridge.run_folder import FlownDesign, write_design_files

    cfg = load_config(None, _NEAR_TRIM)
    design = FlownDesign.of(cfg, build_controller(cfg, resolve_gains(cfg), plant_from_config(cfg), "off"))
    ticks = iter(range(0, 100, 4))
    write_design_files(tmp_path, [design] * 4, [0, 1, 2, 3], budget_s=10.0, clock=lambda: float(next(ticks)))
    docs = [json.loads((tmp_path / name).read_text()) for name in ("design.json", "design-1.json", "design-2.json")]
    assert [d["largest_d_bar"] is not None for d in docs] == [True, True, True]
    assert json.loads((tmp_path / "design-3.json").read_text())["largest_d_bar"] is None
    assert all(d["region"] == docs[0]["region"] for d in docs)  # the rest of each document as always
