"""The documentation site (docs/, issue 21): it builds with no warning, every registered id has
its page whose spaces tables are the live env's, the results pages cover every committed
study and run, and the guides' examples run.

The build is one fresh ``python -m sphinx -W --keep-going -b html`` into a temporary folder,
shared by the tests of this module (about 15 s on an idle 2-core machine, 30-45 s loaded).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sar_gym

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path[:0] = [str(DOCS / "_scripts"), str(DOCS / "_ext")]

import gen_env_pages  # noqa: E402  (docs/_scripts)
import gen_results  # noqa: E402
from md_docstrings import escape_inline, md_to_rst  # noqa: E402  (docs/_ext)

IDS = [i for i in gym.registry if i.startswith("sar_gym/")]


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site, built once from scratch (a fresh doctree cache, so every warning shows)."""
    out = tmp_path_factory.mktemp("docs")
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(out / "doctrees"), str(DOCS), str(out / "html")],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"the build failed:\n{proc.stderr[-4000:]}"
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr[-4000:]
    return out / "html"


@pytest.mark.slow
def test_site_builds_without_warnings(site: Path) -> None:
    for page in ("index", "environments/index", "results/index", "api/index", "api/glossary",
                 "guides/paper", "guides/safety"):
        assert (site / f"{page}.html").is_file(), page


@pytest.mark.slow
def test_every_registered_id_has_its_page(site: Path) -> None:
    assert {"sar_gym/SafeFold-v0", "sar_gym/SafeFold3D-v0"} <= set(IDS)
    index = (site / "environments" / "index.html").read_text()
    for env_id in IDS:
        name = gen_env_pages.page_name(env_id)
        page = site / "environments" / f"{name}.html"
        assert page.is_file(), f"{env_id} has no page"
        assert f'href="{name}.html"' in index, f"the environments index does not link {env_id}"
        assert f"gym.make(&quot;{env_id}&quot;)" in page.read_text()
    pages = {p.stem for p in (site / "environments").glob("*.html")} - {"index"}
    assert pages == {gen_env_pages.page_name(i) for i in IDS}, "a page of no registered id"


@pytest.mark.slow
@pytest.mark.parametrize("env_id", IDS)
def test_page_spaces_tables_are_the_live_spaces(site: Path, env_id: str) -> None:
    """The spaces tables of the page the builder read (its ``_sources`` copy) equal the live
    spaces: type, shape, dtype and bounds, the observation's rebuilt field by field."""
    name = gen_env_pages.page_name(env_id)
    text = (site / "_sources" / "environments" / f"{name}.md.txt").read_text()
    tables = gen_env_pages.parse_spaces(text)
    env = gym.make(env_id)
    act, obs = env.action_space, env.observation_space
    layout = env.unwrapped.sar_spec.obs
    assert tables["action"] == {"type": type(act).__name__, "shape": act.shape,
                                "dtype": str(act.dtype), "low": float(act.low.min()),
                                "high": float(act.high.max())}
    assert np.all(act.low == tables["action"]["low"])
    assert np.all(act.high == tables["action"]["high"])
    assert tables["observation"] == {"type": type(obs).__name__, "shape": obs.shape,
                                     "dtype": str(obs.dtype)}
    low = np.full(layout.per_rod, np.nan, dtype=np.float32)
    high = np.full(layout.per_rod, np.nan, dtype=np.float32)
    for f in tables["fields"]:
        assert layout.slice(f["field"]) == slice(f["start"], f["stop"]), f
        low[f["start"]:f["stop"]] = f["low"]
        high[f["start"]:f["stop"]] = f["high"]
    np.testing.assert_array_equal(np.tile(low, layout.n_edges), obs.low)
    np.testing.assert_array_equal(np.tile(high, layout.n_edges), obs.high)
    env.close()


def test_parse_spaces_sees_a_wrong_table() -> None:
    """The spaces check can fail: a bound edited in the table reads back edited."""
    env = gym.make("sar_gym/FiveLink-v0")
    text = gen_env_pages.spaces_tables(env)
    good = gen_env_pages.parse_spaces(text)
    bad = gen_env_pages.parse_spaces(text.replace("| `rate` | 2–3 | `-50.0` |",
                                                  "| `rate` | 2–3 | `-49.0` |"))
    assert good["fields"][1]["low"] == -50.0 and bad["fields"][1]["low"] == -49.0
    assert good["action"]["shape"] == (5,) and good["observation"]["shape"] == (50,)


@pytest.mark.slow
def test_every_page_has_a_gif_of_the_law_and_of_the_committed_policy(site: Path) -> None:
    gifs = DOCS / "_static" / "gifs"
    for env_id in IDS:
        name = gen_env_pages.page_name(env_id)
        html = (site / "environments" / f"{name}.html").read_text()
        law = gifs / f"{name}.gif"
        assert law.is_file() and law.stat().st_size < 500 * 1024, law
        assert f"{name}.gif" in html
        if (ROOT / "results" / name / "model.zip").exists():
            learned = gifs / f"{name}-learned.gif"
            assert learned.is_file() and learned.stat().st_size < 500 * 1024, learned
            assert f"{name}-learned.gif" in html
    # Reorient's closed shape cycle has its own GIF on its page (gen_gifs.cycle_policy)
    cycle = gifs / "Reorient-v0-cycle.gif"
    assert cycle.is_file() and cycle.stat().st_size < 500 * 1024
    assert "Reorient-v0-cycle.gif" in (site / "environments" / "Reorient-v0.html").read_text()


@pytest.mark.slow
def test_results_pages_cover_every_committed_study_and_run(site: Path) -> None:
    results = ROOT / "results"
    expected = list(results.glob("**/study.json"))
    expected += [p for p in results.glob("**/report.json")
                 if "trials" not in p.relative_to(results).parts]
    assert expected
    for path in expected:
        page = "-".join(path.parent.relative_to(results).parts)
        html = site / "results" / f"{page}.html"
        assert html.is_file(), f"{path} has no results page"
    # every cell of a study's IQM table is on its page as study.json has it (mm, 4 digits)
    path = next(p for p in expected if p.name == "study.json")
    study = json.loads(path.read_text())
    page = "-".join(path.parent.relative_to(results).parts)
    text = (site / "_sources" / "results" / f"{page}.md.txt").read_text()
    for name, variant in study["variants"].items():
        row = next(line for line in text.splitlines() if line.startswith(f"| `{name}` | "))
        for cell in variant["conditions"].values():
            assert f"{1000 * cell['iqm']:.4g} [{1000 * cell['ci'][0]:.4g}, " in row, (name, row)


def _safe_study() -> dict:
    """A study.json as agents.study writes it for a Safe id: a cost block, costs per cell."""
    def cell(iqm: float, cost: float, rate: float) -> dict:
        return {"iqm": iqm, "ci": [iqm * 0.9, iqm * 1.1], "per_seed": [iqm], "mean": iqm,
                "p_improvement": 0.25, "success": 0.5,
                "cost": {"mean": cost, "mean_ci": [cost - 1, cost + 1], "iqm": cost},
                "collision_rate": rate, "collision_rate_ci": [rate / 2, min(1.0, rate * 1.5)]}

    return {"env_id": "sar_gym/SafeFold-v0", "seeds": [0, 1],
            "variants": {"ppo_lagrangian": {"kind": "learned",
                                            "conditions": {"nominal": cell(0.05, 3.0, 0.4)}},
                         "baseline_tuned": {"kind": "analytic",
                                            "conditions": {"nominal": cell(0.04, 40.0, 1.0)}}},
            "score": {"metric": "rms_edge_error", "unit": "m", "lower_is_better": True,
                      "reference": "baseline_tuned"},
            "cost": {"cost_limit": 6.25},
            "meta": {"budgets": {"total_timesteps": 1000, "episodes": 2}, "eval_seed": 1000000,
                     "machine": {"cpu": "test"}}}


def test_results_pages_show_cost_and_collision_rate(tmp_path: Path) -> None:
    """A Safe study (cost, collision_rate) gets its cost and collision-rate tables; a
    study.json that lands later is picked up by the next run."""
    results, out = tmp_path / "results", tmp_path / "out"
    (results / "study-SafeFold-v0").mkdir(parents=True)
    (results / "study-SafeFold-v0" / "study.json").write_text(json.dumps(_safe_study()))
    gen_results.main(results, out)
    text = (out / "study-SafeFold-v0.md").read_text()
    assert "## Episode cost" in text and "Cost limit (`train.py --cost-limit`): 6.25" in text
    assert "| `ppo_lagrangian` | 3 [2, 4]; 3 |" in text
    assert "| `baseline_tuned` | 100% [50, 100] |" in text
    assert "**40 [36, 44]**" in text  # the best IQM in bold, in mm
    assert "[study-SafeFold-v0](study-SafeFold-v0.md)" in (out / "index.md").read_text()
    # a run's report.json with the cost columns (agents.evaluation.report on an env with collisions)
    entry = {"mean": 2.0, "ci_low": 1.0, "ci_high": 3.0}
    summary = {k: entry for k in ("return", "rms_edge_error", "worst_half_rms",
                                  "final_edge_error", "effort", "peak_lambda", "cost",
                                  "min_clearance")}
    summary |= {"success": {"mean": 0.5, "ci_low": 0.25, "ci_high": 0.75},
                "collision_rate": {"mean": 1.0, "ci_low": 1.0, "ci_high": 1.0}}
    (results / "SafeFold-v0").mkdir()
    (results / "SafeFold-v0" / "report.json").write_text(json.dumps(
        {"ppo": summary, "meta": {"env_id": "sar_gym/SafeFold-v0", "episodes": 4}}))
    gen_results.main(results, out)
    report = (out / "SafeFold-v0.md").read_text()
    assert "| success | cost | collision_rate | min_clearance |" in report
    assert "| 50% [25, 75] | 2 [1, 3] | 100% [100, 100] | 2 [1, 3] |" in report
    (results / "study-SafeFold3D-v0").mkdir()
    study = _safe_study() | {"env_id": "sar_gym/SafeFold3D-v0"}
    (results / "study-SafeFold3D-v0" / "study.json").write_text(json.dumps(study))
    gen_results.main(results, out)
    assert (out / "study-SafeFold3D-v0.md").is_file()


def test_markdown_docstrings_become_rst() -> None:
    """The autodoc rewrite: a pipe table becomes a list-table, |x| and a stray * are escaped,
    a fence becomes a code block, and literals and roles are left alone."""
    lines = ["## Rewards", "", "| k | what |", "|---|---|", "| `a` | \\|x\\| |", "",
             "r = -|u_j|² and [*centre, radius], ``a|b`` and :class:`X`; *kept*", "",
             "```python", "x = a | b", "```"]
    rst = md_to_rst(lines)
    assert rst[0] == ".. rubric:: Rewards"
    assert ".. list-table::" in rst and "   * - k" in rst and "     - \\|x\\|" in rst
    assert "r = -\\|u_j\\|² and [\\*centre, radius], ``a|b`` and :class:`X`; *kept*" in rst
    assert ".. code-block:: python" in rst and "   x = a | b" in rst
    assert escape_inline("`code` and **bold**") == "``code`` and **bold**"


def _examples() -> list[tuple[str, str]]:
    blocks = []
    for path in sorted([DOCS / "index.md", *(DOCS / "guides").glob("*.md")]):
        for code in re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S):
            blocks.append((path.relative_to(DOCS).as_posix(), code))
    return blocks


EXAMPLES = _examples()


@pytest.mark.parametrize("where,code", EXAMPLES,
                         ids=[f"{where}:{i}" for i, (where, _) in enumerate(EXAMPLES)])
def test_guide_examples_run(where: str, code: str) -> None:
    """Every ```python block of the guides runs, but those that train (``.learn(``: the
    SuperSuit example, whose path tests/test_parallel_env.py trains)."""
    if ".learn(" in code:
        pytest.skip("trains a model: tests/test_parallel_env.py trains SuperSuit with SB3")
    exec(compile(code, where, "exec"), {})


@pytest.mark.slow
def test_every_export_is_in_the_exports_table(site: Path) -> None:
    html = (site / "api" / "sar_gym.html").read_text()
    for name in sar_gym.__all__:
        assert f"sar_gym.{name}" in html, name
