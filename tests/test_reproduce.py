"""The reproduction CLI (paper, Sections III-A, IV and V): ``python -m sar_gym.reproduce``.

It must write the Fig. 2c / Fig. 3c style plots, robot frames, multiplier plots, the residual-bound
plot of eq. (bound) and the 3D five-link figure, and print the edge-error table of the two paper
runs (and the 3D run), the smallest beta_2 of eq. (bound) along the two-link run and the
motivating example's M(q) and M(q)^-1; ``--no-plots`` prints only.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sar_gym import reference, reproduce, scenarios, simulate
from sar_gym.residual_bound import bound_series, residual_field, smallest_beta2

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = [
    "fig2c_two_link.png", "fig3c_five_link.png",
    "frames_two_link.png", "frames_five_link.png",
    "multipliers_two_link.png", "multipliers_five_link.png",
    "residual_bound_two_link.png", "five_link_3d.png",
]
NAMES = ("two_link", "five_link", "five_link_3d")
ROOT_LABELS = (["root", "y"], ["root", "z"])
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
        if len(parts) >= 4 and parts[0] in NAMES:
            if parts[1:3] in ROOT_LABELS:
                rows[(parts[0], " ".join(parts[1:3]))] = [float(v) for v in parts[3:]]
            else:
                rows[(parts[0], parts[1])] = [float(v) for v in parts[2:]]
    return rows


def check_table(text: str) -> None:
    assert "Edge errors |r_ej - r_ej,d|" in text
    assert "t = 1 s" in text and "t = 3 s" in text and "t = 6 s" in text
    rows = parse_table(text)
    assert set(rows) == set(EXPECTED) | {("two_link", "root y"), ("five_link", "root y")} | {
        ("five_link_3d", str(j)) for j in range(1, 6)} | {("five_link_3d", "root z")}
    for key, expected in EXPECTED.items():
        assert len(rows[key]) == 3, key
        for got, want in zip(rows[key], expected, strict=True):
            assert abs(got - want) <= 1e-4, (key, got, want)
    for (name, k), y in ROOT_Y.items():
        assert abs(rows[(name, "root y")][k] - y) <= 1e-4, name


def parse_beta2(text: str) -> tuple[float, float]:
    """(beta_2, t) from the line 'smallest beta_2 for which eq. (bound) holds ...: B (tight at t =
    T s)'."""
    [line] = [ln for ln in text.splitlines() if ln.startswith("smallest beta_2 for which eq. "
                                                              "(bound) holds along the two-link")]
    value, tight = line.split(": ", 1)[1].split(" (tight at t = ")
    return float(value), float(tight.removesuffix(" s)"))


def parse_matrix(text: str, header: str) -> np.ndarray:
    """The 3 x 3 matrix printed on the three lines after the line ``header``."""
    lines = text.splitlines()
    k = lines.index(header)
    return np.array([[float(v) for v in ln.split()] for ln in lines[k + 1:k + 4]])


def check_motivating_example(text: str) -> None:
    """M(q) of Section III-A, printed with zeros at (2,3) and (3,2), and its dense inverse."""
    assert "Motivating example (Section III-A): two pendulums on a cart" in text
    M, Minv = parse_matrix(text, "M(q) ="), parse_matrix(text, "M(q)^-1 =")
    assert M.shape == Minv.shape == (3, 3)
    assert M[1, 2] == 0.0 and M[2, 1] == 0.0
    assert np.all(M[[0, 0, 1, 1, 2, 2], [0, 1, 0, 1, 0, 2]] != 0)  # only those two are zero
    assert np.all(Minv != 0)  # the inverse is dense
    np.testing.assert_allclose(Minv @ M, np.eye(3), atol=1e-6)
    # the paper's formula at the printed state, with the scenario's masses and lengths
    system = scenarios.cart_two_pendulums().system
    (m1, m2, m3), (l1, l2) = system.masses, system.lengths
    q = reproduce.MOTIVATING_Q
    paper = np.array([
        [m1 + m2 + m3, m2 * l1 * np.cos(q[1]), m3 * l2 * np.cos(q[2])],
        [m2 * l1 * np.cos(q[1]), m2 * l1**2, 0.0],
        [m3 * l2 * np.cos(q[2]), 0.0, m3 * l2**2],
    ])
    np.testing.assert_allclose(M, paper, rtol=1e-7)
    np.testing.assert_allclose(Minv, np.linalg.inv(paper), rtol=1e-7)
    assert "zeros at (2,3) and (3,2)" in text and "M(q)^-1 is dense" in text


@pytest.mark.slow
def test_main_writes_figures_and_prints_table(tmp_path, capsys):
    """main(['--out', DIR]) writes the eight non-empty PNGs (Fig. 2c, Fig. 3c, frames, lambda and
    sigma(J) plots, the residual bound and the 3D run) and prints the Section V error table with
    the reference values, the 3D run's rows, beta_2 of eq. (bound) and the Section III-A
    matrices."""
    out = tmp_path / "figs"
    trajs = reproduce.main(["--out", str(out)])
    assert [tr.scenario.name for tr in trajs] == list(NAMES)
    written = sorted(p.name for p in out.iterdir())
    assert written == sorted(FIGURES)
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC), name
        assert len(data) > 10_000, name
    text = capsys.readouterr().out
    check_table(text)
    # the 3D run's rows are its own edge errors and root height z (the last coordinate)
    rows = parse_table(text)
    tr3 = trajs[2]
    assert tr3.Q.shape[-1] == 3
    for n, t in enumerate(reference.TIMES):
        k = tr3.at(t)
        for j in range(5):
            assert rows[("five_link_3d", str(j + 1))][n] == pytest.approx(
                tr3.edge_error[k, j], rel=1e-4, abs=1e-12)
        assert rows[("five_link_3d", "root z")][n] == pytest.approx(tr3.Q[k, 0, 2], rel=1e-4)
    beta2, t_tight = parse_beta2(text)
    want, t_want = smallest_beta2(trajs[0])
    assert beta2 == pytest.approx(want, rel=1e-9)
    assert t_tight == pytest.approx(t_want, abs=0.006)
    check_motivating_example(text)
    assert f"figures written to {out}" in text


def test_main_no_plots_writes_nothing(tmp_path, capsys, monkeypatch):
    """--no-plots prints the table, beta_2 and the matrices but creates neither --out nor the
    default out/ folder."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "figs"
    reproduce.main(["--no-plots", "--out", str(out)])
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    text = capsys.readouterr().out
    check_table(text)
    parse_beta2(text)
    check_motivating_example(text)
    assert "figures written" not in text


def test_error_table_of_shorter_run_is_well_formed():
    """error_table lists one row per edge plus the root's height for each trajectory."""
    tr = simulate(scenarios.two_link(), 1.0, 0.01)
    table = reproduce.error_table([tr], times=(0.5, 1.0))
    lines = table.splitlines()
    assert len(lines) == 2 + 3  # header, rule, edges 1-2, root y
    assert "t = 0.5 s" in lines[0]
    k = tr.at(0.5)
    assert float(lines[2].split()[2]) == pytest.approx(tr.edge_error[k, 0], rel=1e-4)
    assert lines[4].split()[1:3] == ["root", "y"]
    assert float(lines[4].split()[3]) == pytest.approx(tr.Q[k, 0, 1], rel=1e-4)


def test_error_table_of_3d_run_prints_root_height_z():
    """For a 3D run (gravity along z) the root's height row is its z, the last coordinate."""
    tr = simulate(scenarios.five_link_3d(), 1.0, 0.01)
    assert tr.Q.shape[-1] == 3
    lines = reproduce.error_table([tr], times=(0.5, 1.0)).splitlines()
    assert len(lines) == 2 + 6  # header, rule, edges 1-5, root z
    name, label = lines[-1].split()[0], lines[-1].split()[1:3]
    assert name == "five_link_3d" and label == ["root", "z"]
    k = tr.at(1.0)
    assert float(lines[-1].split()[4]) == pytest.approx(tr.Q[k, 0, 2], rel=1e-4)
    assert float(lines[2].split()[3]) == pytest.approx(tr.edge_error[k, 0], rel=1e-4)


@pytest.fixture(scope="module")
def two_link_run():
    """Two seconds of the two-link run: the bound of eq. (bound) is tightest within them."""
    return simulate(scenarios.two_link(), 2.0, 0.01)


def independent_residual(tr) -> np.ndarray:
    """X_j from the rod forces: Corollary 1 gives Q̈_e = -L_e Λ Q_e + D^T M^-1 F, so
    -Q_e^T Λ L_e e_j is row j of Q̈_e - D^T M^-1 F (λ recomputed from (Q, Q̇, F))."""
    system = tr.scenario.system
    D = system.tree.incidence
    DtMinvF = np.einsum("ij,tid->tjd", D, tr.F / system.masses[:, None])
    return system.edge_accelerations(tr.Q, tr.Qdot, tr.F) - DtMinvF


def test_residual_field_matches_rod_forces(two_link_run):
    """residual_field (X_j = -Q_e^T Λ L_e e_j, Section IV) equals Q̈_e - D^T M^-1 F of
    Corollary 1 and -D^T M^-1 Γ with the rods' forces Γ = D Λ Q_e on the nodes; and, at a few
    samples, the literal matrix product of the definition."""
    tr = two_link_run
    system = tr.scenario.system
    X = residual_field(system, tr.Q, tr.lam)
    assert X.shape == tr.Qe.shape
    scale = np.abs(X).max()
    assert scale > 1e-3
    np.testing.assert_allclose(X, independent_residual(tr), rtol=0, atol=1e-9 * scale)
    Gamma = system.constraint_forces(tr.Q, tr.Qdot, tr.F)
    from_gamma = -np.einsum("ij,tid->tjd", system.tree.incidence, Gamma / system.masses[:, None])
    np.testing.assert_allclose(X, from_gamma, rtol=0, atol=1e-9 * scale)
    for k in (1, 50, 123):
        Qe, Lam = tr.Qe[k], np.diag(tr.lam[k])
        for j in range(system.n_edges):
            e_j = np.eye(system.n_edges)[j]
            np.testing.assert_allclose(X[k, j], -Qe.T @ Lam @ system.L_e @ e_j,
                                       rtol=1e-12, atol=1e-15)
    # an unbatched state gives the unbatched field
    np.testing.assert_allclose(residual_field(system, tr.Q[50], tr.lam[50]), X[50])


def test_beta2_makes_the_bound_hold_and_is_attained(two_link_run):
    """With the reported beta_2, eq. (bound) ||X_j|| <= beta_2 / sigma(J) Σ_j ||e_v,j||² holds
    for every edge at every sample (X_j from the rod forces, sigma(J) and e_v computed here), and
    holds with equality (to 1e-9, relative) at one sample: no smaller beta_2 would do."""
    tr = two_link_run
    system = tr.scenario.system
    beta2, t_max = smallest_beta2(tr)
    assert np.isfinite(beta2) and beta2 > 0
    X_norm = np.linalg.norm(independent_residual(tr), axis=-1).max(axis=-1)
    J = system.L_e * np.einsum("tjd,tkd->tjk", tr.Qe, tr.Qe)
    sigma = np.linalg.eigvalsh(J)[:, 0]
    assert np.all(sigma > 0)
    e_v = tr.Qe_dot - tr.scenario.desired(tr.t)[1]
    rhs = beta2 / sigma * np.sum(e_v**2, axis=(1, 2))
    slack = 1e-12 * X_norm.max()  # t = 0: the robot is at rest, both sides are ~0
    assert np.all(X_norm <= rhs * (1 + 1e-9) + slack)
    k = tr.at(t_max)
    assert X_norm[k] == pytest.approx(rhs[k], rel=1e-9)
    assert abs(X_norm[k] - rhs[k]) <= 1e-9 * rhs[k]
    s = bound_series(tr)
    assert (s.beta2, s.t_at_max) == (beta2, t_max)
    assert np.isnan(s.ratio[0])  # 0/0 at rest, left out
    assert np.nanmax(s.ratio) == beta2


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
