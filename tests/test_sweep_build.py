"""sim.sweep.build: a sweep resumes only a folder this build wrote; rows and designs of another build (or of an unknown
one) are refused before anything flies, never mixed into this build's table."""

import json
import shutil
from pathlib import Path

import pytest

from sim import sweep
from sim.sweep.build import BUILD_FILE, build_identity, claim_out_folder, source_digest
from sim.sweep.spec_types import SweepConfigError
from support.sweep_files import write_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "config" / "paper.toml").as_posix()

ONE_RUN = f"""
[sweep]
base = "{BASE}"
seed = 5
samples = 1
variants = ["sound_K"]

[set.scenario]
duration_s = 0.5
"""


def _package(root: Path) -> Path:
    pkg = root / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.c").write_text("int f(void) { return 1; }\n")
    (pkg / "conf.toml").write_text("k = 1\n")
    return pkg


def test_the_source_digest_changes_with_a_source_byte_and_not_with_the_location_or_compiled_files(tmp_path):
    pkg = _package(tmp_path / "one")
    digest = source_digest([pkg])
    moved = shutil.copytree(pkg, tmp_path / "two" / "pkg")
    assert source_digest([moved]) == digest
    (moved / "__pycache__").mkdir()
    (moved / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0compiled")
    (moved / "lib.so").write_bytes(b"\x7fELF")
    assert source_digest([moved]) == digest
    for path, text in ((moved / "sub" / "b.c", "int f(void) { return 2; }\n"), (moved / "conf.toml", "k = 2\n")):
        old = path.read_text()
        path.write_text(text)
        assert source_digest([moved]) != digest, path.name
        path.write_text(old)
    (moved / "sub" / "new.py").write_text("")
    assert source_digest([moved]) != digest


def test_this_build_names_its_sources_and_the_libraries_its_numbers_depend_on():
    ident = build_identity()
    assert len(ident["source_digest"]) == 64 and ident == build_identity()
    assert {"numpy", "cvxpy", "clarabel", "jsbsim"} <= set(ident)
    assert ident["_fcb_stage2_tracking"].startswith("compiled")  # this checkout's install built them


def test_an_out_folder_is_claimed_once_and_refused_to_another_build(tmp_path):
    ident = {"source_digest": "a" * 64, "numpy": "2.0"}
    claim_out_folder(tmp_path / "out", ident)
    assert json.loads((tmp_path / "out" / BUILD_FILE).read_text()) == ident
    claim_out_folder(tmp_path / "out", ident)  # the same build resumes
    (tmp_path / "out" / "results.csv").write_text("run_id\n")
    claim_out_folder(tmp_path / "out", ident)
    for other in ({"source_digest": "b" * 64, "numpy": "2.0"}, {"source_digest": "a" * 64, "numpy": "2.1"}):
        with pytest.raises(SweepConfigError, match="another build of fcbridge"):
            claim_out_folder(tmp_path / "out", other)


@pytest.mark.parametrize("content", [None, "{not json", "[1, 2]", "x" * 100_000])
def test_sweep_output_without_a_readable_build_file_is_refused(tmp_path, content):
    out = tmp_path / "out"
    out.mkdir()
    (out / "calibration.csv").write_text("run_id\n")
    if content is not None:
        (out / BUILD_FILE).write_text(content)
    with pytest.raises(SweepConfigError, match="which build of fcbridge wrote them is unknown"):
        claim_out_folder(out, {"source_digest": "a" * 64})


def test_a_build_file_that_is_not_a_regular_file_is_refused_without_reading_it(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / BUILD_FILE).symlink_to("/dev/zero")  # read whole, it would never end
    with pytest.raises(SweepConfigError, match="unknown"):
        claim_out_folder(out, {"source_digest": "a" * 64})


@pytest.mark.loopback
@pytest.mark.timeout(300)
def test_a_sweep_resumes_its_own_folder_and_flies_nothing_into_another_builds(tmp_path):
    spec = sweep.load_sweep(write_sweep(tmp_path, ONE_RUN))
    out = tmp_path / "out"
    first = sweep.run_sweep(spec, out, workers=1, progress=False, plots=False)
    assert first.ran == spec.n_runs and first.errors == 0
    table = (out / "results.csv").read_bytes()
    again = sweep.run_sweep(spec, out, workers=1, progress=False, plots=False)
    assert again.ran == 0 and again.resumed == spec.n_runs
    build = json.loads((out / BUILD_FILE).read_text())
    (out / BUILD_FILE).write_text(json.dumps({**build, "source_digest": "0" * 64}))
    with pytest.raises(SweepConfigError, match="another build of fcbridge"):
        sweep.run_sweep(spec, out, workers=1, progress=False, plots=False)
    assert (out / "results.csv").read_bytes() == table
