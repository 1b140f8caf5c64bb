"""The benchmark harness's records and JSON (with stand-in benchmarks: nothing is timed here), and
that the paper's reference table lives in ``sar_gym.reference`` only.
"""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmarks/ is not installed: import it from the checkout
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402
from benchmarks.harness import Row, Target  # noqa: E402
from sar_gym import reference  # noqa: E402


def _module(monkeypatch: pytest.MonkeyPatch, name: str, run) -> str:
    mod = types.ModuleType(name)
    mod.run = run
    monkeypatch.setitem(sys.modules, name, mod)
    return name


def test_run_suite_json_medians_and_table(monkeypatch, tmp_path):
    """Every run's rows and the per-key median reach the JSON; met is judged on the median."""
    ratios = iter([0.5, 0.3, 0.35])  # median 0.35 meets <= 0.4 although the first run does not

    def run(quick: bool) -> list[Row]:
        r = next(ratios)
        return [Row("fake.speed", "fake step vs peer", "us", 10 * r, 10.0, r, "sar_gym/peer",
                    Target("ratio", "<=", 0.4), details={"quick": quick}),
                Row("fake.check", "fake agreement", "", 1e-9, target=Target("sar_gym", "<=", 1e-6),
                    correctness=True),
                Row("fake.skip", "fake peer missing", "us", 1.0, skipped="skipped: no peer")]

    name = _module(monkeypatch, "fake_bench_ok", run)
    result = harness.run_suite([name], quick=True, repeat=3, suite="fake", wall_target=60.0)
    out = tmp_path / "sub" / "bench.json"
    assert harness.finish(result, out) == 0
    data = json.loads(out.read_text())
    assert data["schema"] == harness.SCHEMA and data["mode"] == "quick" and data["repeat"] == 3
    assert {"platform", "cpu", "usable_cpus"} <= set(data["machine"])
    assert "numpy" in data["versions"] and "others_cpus_before" in data["load"]
    assert len(data["runs"]) == 3
    for run_ in data["runs"]:
        assert [r["key"] for r in run_["rows"]] == ["fake.speed", "fake.check", "fake.skip",
                                                   "fake.wall"]
        assert run_["rows"][-1]["sar_gym"] == pytest.approx(run_["wall_s"])
    assert [r["rows"][0]["met"] for r in data["runs"]] == [False, True, True]
    median = {r["key"]: r for r in data["median"]}
    assert median["fake.speed"]["ratio"] == pytest.approx(0.35)
    assert median["fake.speed"]["met"] is True
    assert median["fake.speed"]["details"]["runs"] == pytest.approx([0.5, 0.3, 0.35])
    assert median["fake.speed"]["target"] == {"on": "ratio", "op": "<=", "value": 0.4}
    assert median["fake.skip"]["met"] is None and median["fake.skip"]["skipped"]
    assert median["fake.wall"]["target"]["value"] == 60.0
    table = harness.markdown(data["median"])
    assert table.splitlines()[0].split("|")[1:-1] == [
        " comparison ", " sar_gym ", " peer ", " ratio ", " target ", " met ", " runs "]
    row = "| fake step vs peer | 3.5 µs | 10.0 µs | 0.350 sar_gym/peer | ratio ≤ 0.4 | yes |"
    assert row in table


@pytest.mark.slow
def test_wrong_result_and_crash_set_the_exit_status(monkeypatch):
    """A failed correctness row gives exit status 1; a crashing benchmark becomes an error row
    (the others still run) and status 2."""

    def wrong(quick: bool) -> list[Row]:
        return [Row("w.check", "agreement", "", 1.0, target=Target("sar_gym", "<=", 1e-6),
                    correctness=True)]

    def crash(quick: bool) -> list[Row]:
        raise TypeError("kernel signature changed")

    w, c = _module(monkeypatch, "fake_wrong", wrong), _module(monkeypatch, "fake_crash", crash)
    assert harness.run_suite([w], True, 1, "fake")["exit_status"] == 1
    result = harness.run_suite([c, w], True, 1, "fake")
    keys = [r["key"] for r in result["runs"][0]["rows"]]
    assert keys == ["fake_crash.error", "w.check", "fake.wall"]
    assert "TypeError: kernel signature changed" in result["runs"][0]["rows"][0]["skipped"]
    result = harness.run_suite([c], True, 1, "fake")
    assert result["exit_status"] == 2


def test_reference_table_lives_in_one_module():
    """No test, benchmark or sar_gym module holds its own copy of the reference values; the
    reproduction tests read them from sar_gym.reference."""
    values = {v for edges in reference.EDGE_ERRORS.values() for vs in edges.values() for v in vs}
    values |= set(reference.ROOT_Y.values())
    needles = {form.format(v) for v in values if v for form in ("{:.5f}", "{!r}", "{:.1e}")}
    own = ROOT / "sar_gym" / "reference.py"
    for folder in ("tests", "benchmarks", "sar_gym", "agents"):
        for path in (ROOT / folder).rglob("*.py"):
            if path != own:
                text = path.read_text()
                assert not [s for s in needles if s in text], path
    for test in ("test_simulate.py", "test_reproduce.py"):
        text = (ROOT / "tests" / test).read_text()
        assert "reference.EDGE_ERRORS" in text and "reference.ROOT_Y" in text, test
    assert set(reference.EDGE_ERRORS) == {"two_link", "five_link"}
    assert all(len(v) == len(reference.TIMES) for e in reference.EDGE_ERRORS.values()
               for v in e.values())
    assert {t for _, t in reference.ROOT_Y} <= set(reference.TIMES)


@pytest.mark.slow
def test_spatial_benchmark_runs_on_a_tiny_budget(monkeypatch):
    """benchmarks.spatial times the same tree in space and in the plane and reports 3D/2D."""
    from benchmarks import spatial

    monkeypatch.setitem(spatial.SIZES, True, {"steps": 20, "repeat": 2, "warmup": 5})
    monkeypatch.setattr(spatial, "CASES", (("sar_gym/TwoLink-v0", {}),))
    (row,) = spatial.run(quick=True)
    assert row.key == "spatial.TwoLink-v0.2.tangential"
    assert row.sar_gym > 0 and row.peer > 0
    assert row.ratio == pytest.approx(row.sar_gym / row.peer)
    assert row.target == Target("ratio", "<=", spatial.TARGET)
    assert row.details["3d"]["sim_dt"] == row.details["2d"]["sim_dt"]


@pytest.mark.slow
def test_joint_torque_benchmark_runs_on_a_tiny_budget(monkeypatch):
    """benchmarks.joint_torques times a joint-torque step against the tangential one, both
    stepping actions of their own action spaces."""
    from benchmarks import joint_torques

    monkeypatch.setitem(joint_torques.SIZES, True, (20, 2, 5))
    rows = joint_torques.run(quick=True)
    assert [r.key for r in rows] == ["joint_torques.FiveLink-v0", "joint_torques.FiveLink3D-v0"]
    assert rows[0].target == Target("ratio", "<=", 1.2) and rows[1].target is None
    for row in rows:
        assert row.sar_gym > 0 and row.peer > 0
        assert row.ratio == pytest.approx(row.sar_gym / row.peer)


@pytest.mark.slow
def test_first_step_benchmark_times_fresh_processes(monkeypatch):
    """benchmarks.first_step times import, make, reset and one step in fresh processes, against
    Acrobot-v1's in the same run; --quick leaves it out."""
    from benchmarks import __main__ as suite
    from benchmarks import first_step

    monkeypatch.setattr(first_step, "IDS", (("sar_gym/TwoLink-v0", {}),))
    monkeypatch.setattr(first_step, "SAMPLES", 1)
    (row,) = first_step.run(quick=False)
    assert row.key == "first_step.TwoLink-v0"
    assert row.sar_gym > 0 and row.peer > 0 and row.ratio == pytest.approx(row.sar_gym / row.peer)
    assert row.target == Target("sar_gym", "<=", first_step.TARGET_S)
    assert row.details["sar_gym"]["process_s"][0] >= row.sar_gym
    assert "benchmarks.first_step" in suite.SUITE and "benchmarks.first_step" in suite.NOT_QUICK


@pytest.mark.slow
def test_floor_counts_the_kernels_flops():
    """The flop counter compiles the kernel's source and counts the same flops for every RK4
    substep of FiveLink; an env step is its 2 substeps and one more right-hand side."""
    from benchmarks import floor

    cxx = floor.compiler()
    if cxx is None:
        pytest.skip("no C++ compiler")
    flops = floor.count_flops(cxx)
    assert (flops["n"], flops["d"], flops["substeps"]) == (6, 2, 2)
    assert flops["substep_flops"] == flops["substep_flops_next"] > 1000
    runs = flops["by_substeps"]
    assert flops["env_step_flops"] == runs[2]["flops"]
    assert runs[1]["flops"] > flops["substep_flops"]  # the final right-hand side
    assert flops["substep"]["sqrt"] > 0 and flops["substep"]["div"] > 0
