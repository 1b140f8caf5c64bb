"""Conditions under which the paper's controller's assumptions break, as env kwargs.

Every face (``gym.make``, ``gym.make_vec``, :class:`~sar_gym.envs.SB3VecEnv`) takes them; all
are off by default, and then the env is bitwise what it is without them.

| kwarg | default | what changes |
|---|---|---|
| ``mass_range=(lo, hi)`` | None | plant masses m_i = m̄_i · U(lo, hi) per episode (1) |
| ``leader_feedforward`` | ``"exact"`` | f̄_1 = f_l(t), 0 or f_l(t − dt): exact, none, delayed |
| ``obs_noise=σ`` | 0 | N(0, σ²) on the measured observation fields (2) |
| ``action_delay=k`` | 0 | the action chosen at step t is applied at step t + k (zeros before) (5) |
| ``push_force=P``, ``push_prob=p`` | 0, 0 | a push of P N on a random follower (3) |
| ``actuator_limit=s`` | 1 | weak actuators: |a_j| clipped at s, so |u_j| <= s u_max (4) |

(1) The force structure, and the analytic controller, keep the nominal masses m̄_i. Every mass
    the factors can draw, and its inverse, must be finite and positive (checked when the env is
    built, :func:`check_mass_range`).
(2) r_ej/ℓ_j and ṙ_ej/ℓ_j, then clipped to the bounds; the desired fields are exact.
(3) With probability p per step, in a random direction, for one control period.
(4) An action keeps its meaning (u_j = u_max a_j below the limit): a controller that knows u_max
    commands what it did, and the actuator saturates sooner.
(5) k < the episode's ``max_episode_steps`` (checked when the env is built): a longer delay would
    apply no action at all.

In equations (eq. (proposed_controller) with the controller's nominal masses M̄):
F = M̄(1 f̄_1ᵀ/m̄_1 + G + HᵀU) + e_1 (f_l − f̄_1)ᵀ + F_push, and the plant moves as
M Q̈ = F − D Λ Q_e − M g e_d (Theorem 1 with the true M). With f̄_1 = f_l and M = M̄ this is
the paper's law, under which Q̈_e = −L_eΛQ_e + U does not depend on f_l; with f̄_1 ≠ f_l each rod
e_j = (v_k, v_i) below the leader feels (f_l − f̄_1)/m_1 through its root's acceleration.

Draws come from a generator spawned from the env's own at each reset, after the episode's start
and leader force are drawn, so a seed gives the same start under every condition (paired
comparisons) and the same draws every time.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np

__all__ = ["CONDITIONS", "FEEDFORWARD", "SWEEPS", "SWEEP_UNITS", "Conditions",
           "check_mass_range", "make_conditions"]

FEEDFORWARD = ("exact", "none", "delayed")
FF_EXACT, FF_NONE, FF_DELAYED = 0, 1, 2  # the compiled step's codes, in FEEDFORWARD's order

# Named presets (kwargs dicts): each breaks one assumption, "all" breaks them together (the
# robust agent's domain randomisation). Sizes, chosen so that the tuned analytic law loses
# 5-30% of its RMS error under each on TwoLink or FiveLink: masses ±30%; σ = 0.1 (~6° on a
# direction); 3 periods (60 ms at dt = 0.02 s); a 2 N push on a 0.1-0.2 kg follower, 10-20 m/s²
# for 20 ms, on 5% of steps (~25 per 10 s episode); half the actuator limit.
CONDITIONS: dict[str, dict[str, Any]] = {
    "nominal": {},
    "mass_30": {"mass_range": (0.7, 1.3)},
    "no_feedforward": {"leader_feedforward": "none"},
    "delayed_feedforward": {"leader_feedforward": "delayed"},
    "noise": {"obs_noise": 0.1},
    "delay": {"action_delay": 3},
    "push": {"push_force": 2.0, "push_prob": 0.05},
    "weak_actuators": {"actuator_limit": 0.5},
    "all": {"mass_range": (0.7, 1.3), "leader_feedforward": "none", "obs_noise": 0.1,
            "action_delay": 3, "push_force": 2.0, "push_prob": 0.05, "actuator_limit": 0.5},
}

# One-parameter sweeps for the robustness figure: (magnitude, kwargs), the nominal first.
SWEEPS: dict[str, list[tuple[float, dict[str, Any]]]] = {
    "mass": [(x, {"mass_range": (1.0 - x, 1.0 + x)} if x else {})
             for x in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)],
    "noise": [(s, {"obs_noise": s} if s else {}) for s in (0.0, 0.05, 0.1, 0.2, 0.3)],
    "delay": [(float(k), {"action_delay": k} if k else {}) for k in (0, 1, 2, 3)],
    "push": [(f, {"push_force": f, "push_prob": 0.05} if f else {})
             for f in (0.0, 1.0, 2.0, 4.0, 8.0)],
}
SWEEP_UNITS = {"mass": "mass error ±x (fraction of nominal)",
               "noise": "observation noise σ (normalised units)",
               "delay": "action delay (control periods)",
               "push": "push force (N), on 5% of steps"}


@dataclass(frozen=True)
class Conditions:
    """The validated condition kwargs of one env (see the module's table)."""

    mass_range: tuple[float, float] | None = None
    leader_feedforward: str = "exact"
    obs_noise: float = 0.0
    action_delay: int = 0
    push_force: float = 0.0
    push_prob: float = 0.0
    actuator_limit: float = 1.0

    @property
    def feedforward_code(self) -> int:
        return FEEDFORWARD.index(self.leader_feedforward)

    @property
    def drawn(self) -> bool:
        """Whether anything is drawn per episode or step (the feed-forward and the actuator
        limit are not)."""
        return (self.mass_range is not None or self.obs_noise > 0 or self.action_delay > 0
                or (self.push_force > 0 and self.push_prob > 0))


def _number(name: str, value: Any, *, low: float = 0.0, high: float = np.inf,
            open_low: bool = False) -> float:
    ok = isinstance(value, Real) and not isinstance(value, bool)
    x = float(value) if ok else np.nan
    if not (np.isfinite(x) and (x > low if open_low else x >= low) and x <= high):
        lo = f"> {low:g}" if open_low else f">= {low:g}"
        hi = f" and <= {high:g}" if np.isfinite(high) else ""
        raise ValueError(f"{name} must be a finite real number {lo}{hi}, got {value!r}")
    return x


def check_mass_range(mass_range: tuple[float, float] | None, nominal_low: float,
                     nominal_high: float) -> None:
    """Check that ``mass_range`` draws only masses the step can use, from the nominal masses'
    range [nominal_low, nominal_high] (kg): every m_i = m̄_i · U(lo, hi) positive and finite, and
    its derived quantities, 1/m_i and the edge Laplacian's entries (up to 2/m_i), finite. A
    factor that passes :func:`make_conditions` (lo > 0, finite) can still fail here: 5e-324 makes
    a mass of 0 or a subnormal one, whose inverse is inf.

    Raises:
        ValueError: naming ``mass_range``, the masses it would draw and what is not finite.
    """
    if mass_range is None:
        return
    lo, hi = mass_range
    with np.errstate(all="ignore"):
        m_lo, m_hi = np.float64(nominal_low) * lo, np.float64(nominal_high) * hi
        inv = np.float64(2.0) / m_lo  # the edge Laplacian's largest entry, 1/m_i + 1/m_k
        ok = m_lo > 0 and np.isfinite(m_hi) and np.isfinite(inv)
    if not ok:
        raise ValueError(
            f"mass_range={mass_range!r} would draw masses m_i = m̄_i · U(lo, hi) from {m_lo:g} to "
            f"{m_hi:g} kg (the nominal m̄_i are {nominal_low:g} to {nominal_high:g} kg), where m "
            f"or 1/m is not a finite positive number (1/m up to {inv / 2:g}); choose factors "
            "that keep both finite, e.g. (0.7, 1.3)")


def make_conditions(*, mass_range: Any = None, leader_feedforward: str = "exact",
                    obs_noise: float = 0.0, action_delay: int = 0, push_force: float = 0.0,
                    push_prob: float = 0.0, actuator_limit: float = 1.0) -> Conditions:
    """Validate the condition kwargs.

    Raises:
        ValueError: naming the kwarg, what was expected and the bad value (lo > hi, a negative
            or NaN value, a probability above 1, a non-integer delay, an unknown feed-forward).
    """
    rng = None
    if mass_range is not None:
        try:
            pair = tuple(mass_range)
        except TypeError:
            pair = ()
        if len(pair) != 2:
            raise ValueError(f"mass_range must be a pair (lo, hi) of mass factors, got "
                             f"{mass_range!r}")
        lo = _number("mass_range's lo", pair[0], open_low=True)
        hi = _number("mass_range's hi", pair[1], open_low=True)
        if lo > hi:
            raise ValueError(f"mass_range must have lo <= hi, got {mass_range!r}")
        rng = (lo, hi)
    if not isinstance(leader_feedforward, str) or leader_feedforward not in FEEDFORWARD:
        raise ValueError(f"leader_feedforward must be one of {FEEDFORWARD}, got "
                         f"{leader_feedforward!r}")
    if (isinstance(action_delay, bool) or not isinstance(action_delay, Integral)
            or action_delay < 0):
        raise ValueError(f"action_delay must be an integer >= 0 (control periods), got "
                         f"{action_delay!r}")
    return Conditions(rng, leader_feedforward, _number("obs_noise", obs_noise), int(action_delay),
                      _number("push_force (N)", push_force),
                      _number("push_prob", push_prob, high=1.0),
                      _number("actuator_limit", actuator_limit, open_low=True, high=1.0))
