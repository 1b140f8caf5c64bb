"""The env's step as named, compiled stages over B systems, in the manner of Gymnasium's ``phys2d``.

One control period of system b is

    action  → :func:`edge_inputs_from_action` (u_max · clip(a), held over the period)
    f_l(t)  → :func:`leader_force_samples` (the leader's sinusoids at the RK4 stage times)
            → :func:`feedforward_samples` (the f̄_1 the followers are told: f_l, 0 or delayed)
    state   → :func:`transition` (the kernel's integrate_one: the only physics)
            → :func:`desired` (Q_e,d(t) and its exact derivatives)
            → :func:`observation`, :func:`measurements`, :func:`reward`, :func:`terminal`

and :func:`step_batch` composes them over a range of systems, without the GIL, so that threads
can share a batch (:class:`~sar_gym.envs.batch.SARBatch`). The stages are C++ compiled at install
time (``sar_gym/_native/step.hpp``, one function per stage under the names above, with this
module's docs as comments), run by the extension ``sar_gym._core``; :data:`STAGES` says what each
does. In space with tangential inputs the step also carries each rod's frame vector b_j
(``transport_frame``, seeded by ``init_frame``). The single env, the vector env and the SB3
adapter call the same compiled function, so they agree to the last bit. Every record is a named
tuple: :class:`StepParams` (the task's constants), :class:`Shape` (the desired trajectory),
:class:`LeaderForces`, and the batch's :class:`State`, :class:`Outputs` and :class:`Buffers`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from sar_gym.conditions import FF_DELAYED, FF_EXACT, FF_NONE
from sar_gym.envs.spec import (
    ANGULAR_SPEED,
    COLLISION,
    DESIRED_ACCELERATION,
    DESIRED_DIRECTION,
    DESIRED_RATE,
    DIRECTION,
    EFFORT,
    MSE,
    OBS_FIELDS,
    PEAK_OMEGA,
    RATE,
    RESIDUAL,
    REWARD,
    SATURATION,
    TRACKING,
    VELOCITY,
)
from sar_gym.kernel import _core
from sar_gym.model import EdgeInputs, Model, Trace

Array = NDArray[np.float64]


class StepParams(NamedTuple):
    """The constants of one task's step (see :class:`sar_gym.SAREnv` for their meaning)."""

    dt: float
    h: float  # the RK4 step, dt / substeps
    substeps: int
    u_max: float
    omega_max: float
    w_tracking: float
    w_velocity: float
    w_effort: float
    sampled_force: bool  # f_l given as samples (a user callable) instead of sinusoids
    feedforward: int = FF_EXACT  # the followers' f̄_1: FF_EXACT f_l, FF_NONE 0, FF_DELAYED f_l(t-dt)
    a_max: float = 1.0  # |a_j| is clipped here: the actuator limit, a fraction of u_max
    frame: bool = False  # tangential in space: a_j on each rod's transported frame (State.frame)
    collisions: int = 0  # the index of the env's collisions mode in geometry.COLLISION_MODES


class Shape(NamedTuple):
    """The desired edge trajectories φ_j(t) = φ0_j + A_j cos(ω t + ψ_j) of every system's
    EdgeAngleShape: phi0, amplitude, phase (B, n-1), omega (B,); in space also the out-of-plane
    angle χ_j(t) = χ0_j + B_j cos(ω t + ψ'_j): chi0, chi_amplitude, chi_phase (B, n-1)."""

    phi0: Array
    amplitude: Array
    omega: Array
    phase: Array
    chi0: Array
    chi_amplitude: Array
    chi_phase: Array


class LeaderForces(NamedTuple):
    """f_l(t) of every system: offset + Σ_k amplitude_k cos(ω_k t + ψ_k), or given samples.

    amplitude (B, K, d), omega and phase (B, K), offset (B, d); samples (B, 2 substeps + 1, d);
    ff_samples (B, 2 substeps + 1, d): the f̄_1 the followers are told, when it is not f_l;
    push (B, n, d): the pushes on the nodes over the coming period (zeros: none).
    """

    amplitude: Array
    omega: Array
    phase: Array
    offset: Array
    samples: Array
    ff_samples: Array
    push: Array


class State(NamedTuple):
    """The batch's state: Q, Qdot (B, n, d), t (B,), the status code (B,) of the last step and,
    for tangential inputs in space, each rod's frame vector b_j (B, n-1, d) (see
    :func:`transport_frame`; unused otherwise)."""

    Q: Array
    Qdot: Array
    t: Array
    status: NDArray[np.int64]
    frame: Array


class Outputs(NamedTuple):
    """What a step reports: obs (B, per_rod (n-1)) float32, stat (B, N_STAT), edge_error (B, n-1),
    leader_force (B, d) f_l(t) at the end of the step, Rd3 (B, 3, n-1, d) Q_e,d and derivatives,
    rod_terms (B, n-1, 3) each rod's share of the reward's tracking, velocity and effort terms
    (‖e_c,j‖²/ℓ_j², ‖e_v,j‖²/ℓ_j², ‖a_j‖²), which sum to stat's."""

    obs: NDArray[np.float32]
    stat: Array
    edge_error: Array
    leader_force: Array
    Rd3: Array
    rod_terms: Array


class Buffers(NamedTuple):
    """Scratch the step owns: actions (B, n-1, k), the batched EdgeInputs, the kernel's Trace
    (B, 2, ...): row 0 the start of the step, row 1 its end; work (B, workspace) floats."""

    actions: Array
    inputs: EdgeInputs
    trace: Trace
    work: Array


class Contacts(NamedTuple):
    """The geometry the clearance stage checks and what it reports, when ``collisions`` is on
    (:mod:`sar_gym.geometry`): rod_radius (m), spheres (m, d+1), floor (0,) or (1,); safety
    (B, 3): the period's smallest clearance, its cost (1.0 if a clearance was negative at a
    substep) and the contacts at its end; rod_cost (B, n-1): 1.0 for each rod that touched;
    order (B, n+1) int64 and box (B, 2 (n-1) d): the broad phase's scratch (order keeps the
    rods sorted between substeps, and the last closest pair; -1: sort afresh)."""

    rod_radius: float
    spheres: Array
    floor: Array
    safety: Array
    rod_cost: Array
    order: NDArray[np.int64]
    box: Array


# The columns of Contacts.safety.
MIN_CLEARANCE, COST, CONTACTS = 0, 1, 2

# The stages of one control period, in order, as step.hpp implements them (its comments are these
# docs in full).
STAGES = {
    "edge_inputs_from_action": "w_j = u_max · clip(a_j, -a_max, a_max), ‖a_j‖² into the rod terms; "
                               "the effort Σ‖a_j‖² and the number of clipped entries",
    "leader_force_samples": "f_l at the RK4 stage times t + k h/2, k = 0 .. 2 substeps",
    "feedforward_samples": "the f̄_1 the followers feed forward: f_l (FF_EXACT), 0 (FF_NONE) or "
                           "f_l(max(s − dt, 0)) (FF_DELAYED)",
    "transition": "one control period: `substeps` projected RK4 steps of the kernel "
                  "(kernel.integrate)",
    "transport_frame": "each rod's frame vector b_j carried by the smallest rotation from its "
                       "old direction to its new one (Rodrigues), re-orthonormalised",
    "desired": "Q_e,d(t), Q̇_e,d(t), Q̈_e,d(t) with exact derivatives (trajectories.shape_at)",
    "observation": "per rod r_ej/ℓ_j, ṙ_ej/ℓ_j, r_ej,d/ℓ_j, ṙ_ej,d/ℓ_j, r̈_ej,d/ℓ_j "
                   "(eq. (proposed_future_control)'s inputs), clipped; then b_j and the tree's "
                   "fields when present",
    "measurements": "Σ‖e_c,j‖²/ℓ_j², Σ‖e_v,j‖²/ℓ_j², the mean squared edge error, the rod-length "
                    "residual and the fastest link's rate; ‖r_ej − r_ej,d‖; each rod's terms",
    "reward": "r = −(w_c tracking + w_v velocity + w_u effort) / (n−1)",
    "clearance": "after every RK4 substep, when collisions are on: every counted rod pair's "
                 "and rod-obstacle clearance (geometry.hpp's contacts_at, a sweep and prune for "
                 "large trees), folded into the period's smallest clearance, cost and contacts",
    "terminal": "the kernel's failure code, else ANGULAR_SPEED if a link spun faster than "
                "omega_max, else COLLISION if collisions terminate and one happened, else OK",
}

# The codes step.hpp hard-codes must be spec.py's and conditions.py's.
if (_core.FIELDS != (DIRECTION, RATE, DESIRED_DIRECTION, DESIRED_RATE, DESIRED_ACCELERATION)
        or _core.N_FIELDS != len(OBS_FIELDS)
        or _core.STAT != (REWARD, TRACKING, VELOCITY, EFFORT, MSE, RESIDUAL, PEAK_OMEGA,
                          SATURATION)
        or _core.ANGULAR_SPEED != ANGULAR_SPEED or _core.COLLISION != COLLISION
        or _core.SAFETY != (MIN_CLEARANCE, COST, CONTACTS)
        or _core.FEEDFORWARD != (FF_EXACT, FF_NONE, FF_DELAYED)):
    raise ImportError("sar_gym._core was built from other sources than this sar_gym: rebuild it "
                      "with `pip install -e .`")


# -- the composed step ----------------------------------------------------------------------------
def step_batch(plant: Model, ctrl: Model, params: StepParams, shape: Shape, forces: LeaderForces,
               state: State, out: Outputs, buf: Buffers, lo: int, hi: int,
               contacts: Contacts | None = None) -> bool:
    """Advance systems lo <= b < hi one control period under ``buf.actions`` (B, n-1, k);
    returns False, changing nothing, if any of their actions is not finite. ``plant`` holds the
    tree and masses of every system (each field with a leading B axis); ``ctrl`` the nominal
    models the force structure compensates, batched the same way. Releases the GIL, so that
    threads can step disjoint ranges of one batch at once.

    Per system: :data:`STAGES` in order, then the status into ``state.status`` and, if the
    kernel succeeded, t += dt. With ``params.collisions`` on, the clearance stage runs after
    every RK4 substep and writes ``contacts``' safety and rod_cost. This call checks and binds
    the records each time; the environments bind them once
    (``kernel.bind(step_batch, *records)``) and pass only lo, hi.
    """
    return bool(_core.Step(plant, ctrl, params, shape, forces, state, out, buf,
                           contacts).step(lo, hi))


def place(plant: Model, ctrl: Model, params: StepParams, shape: Shape, forces: LeaderForces,
          state: State, out: Outputs, buf: Buffers, b: int, contacts: Contacts | None = None
          ) -> None:
    """Report system b at its current state, as at the start of an episode: F and λ of a zero
    action (the leader force and gravity compensation only), the observation, no reward. In
    space with tangential inputs, the rods' frames are seeded from their directions. With
    collisions on, the start's clearances are scanned (cost 0)."""
    _core.Step(plant, ctrl, params, shape, forces, state, out, buf, contacts).place(b)


# kernel.bind(step_batch, *records) / kernel.bind(place, *records): the records checked once and
# held by a C++ object, whose method takes only the scalars (lo, hi) or b.
step_batch.bind = lambda *records: _core.Step(*records).step  # type: ignore[attr-defined]
place.bind = lambda *records: _core.Step(*records).place  # type: ignore[attr-defined]
