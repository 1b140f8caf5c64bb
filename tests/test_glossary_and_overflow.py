"""The glossary (docs/api/glossary.md: "one name for one thing") and SARSystem's overflow errors.

* The package source uses none of the retired code names (``Qd`` meant both a velocity and the
  desired shape; the glossary's names are ``Qdot``, ``Qddot``, ``Qe_dot``, ``Qe_ddot`` and
  ``Rd``, ``Rd_dot``, ``Rd_ddot`` for Q_e,d and its derivatives).
* Theorem 1 (``accelerations``), Corollary 1, eq. (edge) (``edge_accelerations``), eq. (Gamma_thm)
  (``constraint_forces``) and ``energy`` never return inf or NaN for finite input, and never warn:
  an overflow of float64 raises the ValueError of ``accelerations``.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import sar_gym
from sar_gym import control, scenarios, trajectories

PACKAGE = Path(sar_gym.__file__).resolve().parent

# Retired code names: a velocity or acceleration spelt Qd / Qdd / Qed / Qedd, the desired edge
# trajectory spelt Qe_d, and per-edge gains spelt kv_ (the glossary has kc, kv).
RETIRED = re.compile(r"\bQd\b|\bQdd\b|\bQed\b|\bQedd\b|kv_|Qe_d\b")

# Files (relative to the package) that may still hold a retired name because their owners have
# not renamed it yet. TODO: empty this set once they have; it is empty now because no file of
# the package holds one.
NOT_YET_RENAMED: frozenset[str] = frozenset()

OVERFLOW = "the dynamics overflowed"


def test_package_source_uses_no_retired_names() -> None:
    """grep sar_gym/**/*.py for the retired names; fail listing file:line."""
    files = sorted(PACKAGE.rglob("*.py"))
    assert files, f"no sources under {PACKAGE}"
    hits = []
    for path in files:
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in NOT_YET_RENAMED:
            continue
        for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if RETIRED.search(line):
                hits.append(f"sar_gym/{rel}:{k}: {line.strip()}")
    assert not hits, "retired names (see docs/api/glossary.md):\n" + "\n".join(hits)


def test_glossary_page_names_the_code_names() -> None:
    """docs/api/glossary.md lists the names the package uses, and no retired one."""
    page = (PACKAGE.parent / "docs" / "api" / "glossary.md").read_text(encoding="utf-8")
    rows = [line for line in page.splitlines() if line.startswith("| ") and "---" not in line]
    code = " ".join(row.split("|")[3] for row in rows[1:])   # the "Code name" column
    for name in ("Qdot", "Qddot", "Qe_dot", "Rd_dot", "Rd_ddot", "kc", "kv", "lam", "f_l"):
        assert f"`{name}`" in code, name
    assert not RETIRED.search(code), RETIRED.search(code)


def test_retired_pattern_catches_what_it_should() -> None:
    """The pattern flags the retired names and leaves the glossary's names alone."""
    for bad in ("Qd = x", "f(Q, Qd)", "Qdd[0]", "Qed @ Qed.T", "Qedd", "kv_edge", "Qe_d = 1"):
        assert RETIRED.search(bad), bad
    for good in ("Qdot", "Qddot", "Qe_dot", "Qe_ddot", "Rd, Rd_dot, Rd_ddot", "Qe_desired",
                 "kc, kv", "Qdot_b"):
        assert not RETIRED.search(good), good


def test_renamed_parameters() -> None:
    """The public parameters carry the glossary's names, in the paper's order."""
    import inspect

    assert list(inspect.signature(control.edge_control).parameters) == [
        "Qe", "Qe_dot", "Rd", "Rd_dot", "Rd_ddot", "kc", "kv"]
    assert list(inspect.signature(control.decentralized_forces).parameters) == [
        "system", "Q", "Qdot", "Rd", "Rd_dot", "Rd_ddot", "f_l", "kc", "kv"]
    assert list(inspect.signature(trajectories.constant_shape).parameters) == ["Rd"]
    # Keywords reach the same law as positions, eq. (proposed_future_control).
    sc = scenarios.five_link()
    Qe = sc.system.edge_coordinates(sc.Q0)
    Rd3 = sc.desired(0.4)
    np.testing.assert_array_equal(
        control.edge_control(Qe, 0 * Qe, *Rd3, sc.kc, sc.kv),
        control.edge_control(Qe=Qe, Qe_dot=0 * Qe, Rd=Rd3[0], Rd_dot=Rd3[1], Rd_ddot=Rd3[2],
                             kc=sc.kc, kv=sc.kv))


def _spinning(sc: scenarios.Scenario, rate: float) -> np.ndarray:
    """Qdot with every rod turning at |ṙ_ej| = rate, tangent to its rod (eq. (vel_const))."""
    system = sc.system
    Qe = system.edge_coordinates(sc.Q0)
    tangent = np.stack([-Qe[:, 1], Qe[:, 0]], axis=-1) / system.lengths[:, None]
    return system.tree.nodes_from_edges(rate * tangent)


def _methods(system: sar_gym.SARSystem, Q: np.ndarray, Qdot: np.ndarray) -> dict:
    return {
        "accelerations": lambda: system.accelerations(Q, Qdot),
        "edge_accelerations": lambda: system.edge_accelerations(Q, Qdot),
        "constraint_forces": lambda: system.constraint_forces(Q, Qdot),
        "energy": lambda: system.energy(Q, Qdot),
    }


@pytest.mark.parametrize("make", [scenarios.two_link, scenarios.five_link])
def test_huge_rates_raise_instead_of_overflowing(make) -> None:
    """|ṙ_ej| from 1e150 to 1e156: every method returns finite values or raises accelerations'
    ValueError, without a RuntimeWarning. Some rates (≈ 2e153) leave Theorem 1's Q̈ and lambda
    finite while Corollary 1's L_e Lambda Q_e overflows: that used to return inf."""
    sc = make()
    system = sc.system
    with pytest.raises(ValueError, match=OVERFLOW) as err:
        system.accelerations(sc.Q0, _spinning(sc, 1e200))
    reference = str(err.value)
    overflowed_alone = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow RuntimeWarning fails the test
        for rate in np.geomspace(1e150, 1e156, 61):
            Qdot = _spinning(sc, float(rate))
            raised = {}
            for name, call in _methods(system, sc.Q0, Qdot).items():
                try:
                    out = call()
                except ValueError as e:
                    assert str(e).startswith(OVERFLOW), (name, rate, str(e))
                    if name != "energy":
                        assert str(e) == reference, (name, rate, str(e))
                    raised[name] = True
                else:
                    for X in out if isinstance(out, tuple) else (out,):
                        assert np.all(np.isfinite(X)), (name, rate)
                    raised[name] = False
            if raised["edge_accelerations"] and not raised["accelerations"]:
                overflowed_alone += 1
    assert overflowed_alone, "no rate overflowed eq. (edge) alone; the test lost its case"


def test_energy_overflow_raises_without_warning() -> None:
    """The kinetic energy 1/2 sum m_i |q̇_i|^2 of |ṙ| ≈ 1e155 exceeds float64: a ValueError like
    accelerations' (not inf and a RuntimeWarning); batched input too."""
    sc = scenarios.two_link()
    Qdot = _spinning(sc, 1e155)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=OVERFLOW):
            sc.system.energy(sc.Q0, Qdot)
        with pytest.raises(ValueError, match=OVERFLOW):
            sc.system.energy(np.stack([sc.Q0, sc.Q0]), np.stack([sc.Qdot0, Qdot]))
        # Large but representable energies are still returned.
        E = sc.system.energy(sc.Q0, _spinning(sc, 1e150))
        assert np.isfinite(E) and E > 1e299


def test_edge_accelerations_at_1e154_raises() -> None:
    """The reported case: |ṙ_ej| ≈ 1e154 on the five-link system."""
    sc = scenarios.five_link()
    with pytest.raises(ValueError, match=OVERFLOW):
        sc.system.edge_accelerations(sc.Q0, _spinning(sc, 1e154))


def test_ordinary_states_unchanged() -> None:
    """Corollary 1, eq. (edge), is still D^T Q̈ of Theorem 1 at an ordinary state."""
    sc = scenarios.five_link()
    system = sc.system
    Qdot = _spinning(sc, 0.7)
    F = np.random.default_rng(1).normal(size=sc.Q0.shape)
    Qddot, _ = system.accelerations(sc.Q0, Qdot, F)
    np.testing.assert_allclose(system.edge_accelerations(sc.Q0, Qdot, F),
                               system.edge_coordinates(Qddot), rtol=1e-10, atol=1e-10)
