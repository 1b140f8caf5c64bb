"""The reproduction CLI (paper, Section V): ``python -m sar_gym.reproduce``.

It must write the Fig. 2c / Fig. 3c style plots, robot frames and multiplier plots, and print the
edge-error table of the two paper runs; ``--no-plots`` prints the table only.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sar_gym import reference, reproduce

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = [
    "fig2c_two_link.png", "fig3c_five_link.png",
    "frames_two_link.png", "frames_five_link.png",
    "multipliers_two_link.png", "multipliers_five_link.png",
]
# (scenario, row label) -> edge errors |r_ej - r_ej,d| at t = 1, 3, 6 s (sar_gym.reference)
EXPECTED = {(name, str(j)): values for name, edges in reference.EDGE_ERRORS.items()
            for j, values in edges.items()}
# (scenario, time index) -> root height y
ROOT_Y = {(name, reference.TIMES.index(t)): y for (name, t), y in reference.ROOT_Y.items()}


def parse_table(text: str) -> dict[tuple[str, str], list[float]]:
    """Rows 'scenario edge v1 v2 v3' (or 'scenario root y v1 v2 v3') of the printed table."""
    rows = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[0] in ("two_link", "five_link"):
            if parts[1:3] == ["root", "y"]:
                rows[(parts[0], "root y")] = [float(v) for v in parts[3:]]
            else:
                rows[(parts[0], parts[1])] = [float(v) for v in parts[2:]]
    return rows


def check_table(text: str) -> None:
    assert "Edge errors |r_ej - r_ej,d|" in text
    assert "t = 1 s" in text and "t = 3 s" in text and "t = 6 s" in text
    rows = parse_table(text)
    assert set(rows) == set(EXPECTED) | {("two_link", "root y"), ("five_link", "root y")}
    for key, expected in EXPECTED.items():
        assert len(rows[key]) == 3, key
        for got, want in zip(rows[key], expected, strict=True):
            assert abs(got - want) <= 1e-4, (key, got, want)
    for (name, k), y in ROOT_Y.items():
        assert abs(rows[(name, "root y")][k] - y) <= 1e-4, name


def test_main_writes_figures_and_prints_table(tmp_path, capsys):
    """main(['--out', DIR]) writes the six non-empty PNGs (Fig. 2c, Fig. 3c, frames, lambda and
    sigma(J) plots) and prints the Section V error table with the reference values."""
    out = tmp_path / "figs"
    trajs = reproduce.main(["--out", str(out)])
    assert [tr.scenario.name for tr in trajs] == ["two_link", "five_link"]
    written = sorted(p.name for p in out.iterdir())
    assert written == sorted(FIGURES)
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC), name
        assert len(data) > 10_000, name
    text = capsys.readouterr().out
    check_table(text)
    assert f"figures written to {out}" in text


def test_main_no_plots_writes_nothing(tmp_path, capsys, monkeypatch):
    """--no-plots prints the table but creates neither --out nor the default out/ folder."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "figs"
    reproduce.main(["--no-plots", "--out", str(out)])
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    text = capsys.readouterr().out
    check_table(text)
    assert "figures written" not in text


def test_error_table_of_shorter_run_is_well_formed():
    """error_table lists one row per edge plus the root's height for each trajectory."""
    from sar_gym import scenarios, simulate

    tr = simulate(scenarios.two_link(), 1.0, 0.01)
    table = reproduce.error_table([tr], times=(0.5, 1.0))
    lines = table.splitlines()
    assert len(lines) == 2 + 3  # header, rule, edges 1-2, root y
    assert "t = 0.5 s" in lines[0]
    k = tr.at(0.5)
    assert float(lines[2].split()[2]) == pytest.approx(tr.edge_error[k, 0], rel=1e-4)


def test_module_runs_as_script(tmp_path):
    """`python -m sar_gym.reproduce --no-plots` exits 0 and prints the table, writing nothing."""
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "sar_gym.reproduce", "--no-plots"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    check_table(proc.stdout)
    assert list(tmp_path.iterdir()) == []
