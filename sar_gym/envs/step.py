"""The env's step as named, compiled stages over B systems, in the manner of Gymnasium's ``phys2d``.

One control period of system b is

    action  → :func:`edge_inputs_from_action` (u_max · clip(a), held over the period)
    f_l(t)  → :func:`leader_force_samples` (the leader's sinusoids at the RK4 stage times)
            → :func:`feedforward_samples` (the f̄_1 the followers are told: f_l, 0 or delayed)
    state   → :func:`transition` (kernel.integrate_one: the only physics)
            → :func:`desired` (Q_e,d(t) and its exact derivatives)
            → :func:`observation`, :func:`measurements`, :func:`reward`, :func:`terminal`

and :func:`step_batch` composes them over a range of systems, without the GIL, so that threads
can share a batch (:class:`~sar_gym.envs.batch.SARBatch`). The single
env, the vector env and the SB3 adapter call the same compiled function, so they agree to the last
bit. Every record is a named tuple: :class:`StepParams` (the task's constants), :class:`Shape`
(the desired trajectory), :class:`LeaderForces`, and the batch's :class:`State`,
:class:`Outputs` and :class:`Buffers`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sar_gym import kernel
from sar_gym.conditions import FF_DELAYED, FF_EXACT, FF_NONE
from sar_gym.envs.spec import (
    ANGULAR_SPEED,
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
from sar_gym.model import EdgeInputs, Exogenous, Model, Trace
from sar_gym.trajectories import shape_at, sinusoids_at

Array = NDArray[np.float64]
_N_FIELDS = len(OBS_FIELDS)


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


# As in the kernel: no reference counting (nothing here allocates or returns an array).
_jit = njit(cache=True, error_model="numpy", fastmath={"contract"}, _nrt=False)
_jit_inline = njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always",
                   _nrt=False)


# -- the stages -----------------------------------------------------------------------------------
@_jit_inline
def unit_edge(Q, parents, j):
    """r_ej / |r_ej| of a rod in space, as three floats."""
    i = j + 1
    k = parents[i]
    x, y, z = Q[i, 0] - Q[k, 0], Q[i, 1] - Q[k, 1], Q[i, 2] - Q[k, 2]
    inv = 1.0 / np.sqrt(x * x + y * y + z * z)
    return x * inv, y * inv, z * inv


@_jit_inline
def seed_frame(r0, r1, r2, frame, j):
    """A first frame vector b_j ⊥ the unit vector r: the out-of-plane axis y made orthogonal to
    r (x when r is within ~25° of ±y), normalised, into frame[j]. In the x-z plane this is y
    itself, so that r̂ × b_j is the plane's tangent n̂_j of the planar tangential input."""
    if abs(r1) < 0.9:
        x, y, z = -r1 * r0, 1.0 - r1 * r1, -r1 * r2
    else:
        x, y, z = 1.0 - r0 * r0, -r0 * r1, -r0 * r2
    inv = 1.0 / np.sqrt(x * x + y * y + z * z)
    frame[j, 0] = x * inv
    frame[j, 1] = y * inv
    frame[j, 2] = z * inv


@_jit_inline
def init_frame(Q, parents, frame):
    """Every rod's frame vector b_j from its direction alone (:func:`seed_frame`): at the start
    of an episode, or wherever a state is placed."""
    for j in range(frame.shape[0]):
        r0, r1, r2 = unit_edge(Q, parents, j)
        seed_frame(r0, r1, r2, frame, j)


@_jit_inline
def transport_frame(Q_old, Q, parents, frame):
    """Carry each rod's frame vector b_j from its direction u at the start of the step to its
    direction v now by the smallest rotation between them (Rodrigues, about u × v), then
    re-orthonormalise it against v.

    A frame that is a function of the direction alone must be singular somewhere on the sphere
    (the hairy-ball theorem): the spherical basis (e_θ, e_φ) spins about a rod that passes a
    pole. The transported frame is nowhere singular and turns only as the rod does, so an action
    means the same push before and after a pole; the price is that b_j depends on the rod's
    path, so it is part of the state and of the observation."""
    for j in range(frame.shape[0]):
        u0, u1, u2 = unit_edge(Q_old, parents, j)
        v0, v1, v2 = unit_edge(Q, parents, j)
        c = u0 * v0 + u1 * v1 + u2 * v2
        if not c > -0.9:  # no rod turns ~150° in one step; re-seed rather than divide by ~0
            seed_frame(v0, v1, v2, frame, j)
            continue
        w0, w1, w2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        b0, b1, b2 = frame[j, 0], frame[j, 1], frame[j, 2]
        c0, c1, c2 = w1 * b2 - w2 * b1, w2 * b0 - w0 * b2, w0 * b1 - w1 * b0  # w × b
        s = 1.0 / (1.0 + c)  # R b = b + w × b + w × (w × b) / (1 + c)
        x0 = b0 + c0 + (w1 * c2 - w2 * c1) * s
        x1 = b1 + c1 + (w2 * c0 - w0 * c2) * s
        x2 = b2 + c2 + (w0 * c1 - w1 * c0) * s
        p = x0 * v0 + x1 * v1 + x2 * v2
        x0, x1, x2 = x0 - p * v0, x1 - p * v1, x2 - p * v2
        inv = 1.0 / np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        frame[j, 0] = x0 * inv
        frame[j, 1] = x1 * inv
        frame[j, 2] = x2 * inv


@_jit_inline
def edge_inputs_from_action(params, action, w, rod_terms):
    """w_j = u_max · clip(a_j, -a_max, a_max) (the kernel applies it as u_j = w_j n̂_j, on the
    rod's frame in space, or P_j w_j; a_max = 1 unless the actuators are weak); ‖a_j‖² into
    rod_terms[j, 2]; returns (Σ‖a_j‖² of the clipped action, the number of clipped entries)."""
    effort = 0.0
    clipped = 0
    a_max = params.a_max
    for j in range(action.shape[0]):
        for c in range(action.shape[1]):
            a = action[j, c]
            if a < -a_max or a > a_max:
                clipped += 1
                a = min(max(a, -a_max), a_max)
            effort += a * a
            w[j, c] = params.u_max * a
    for j in range(action.shape[0]):  # a loop of its own, so that effort's sum stays as it was
        rod = 0.0
        for c in range(action.shape[1]):
            a = min(max(action[j, c], -a_max), a_max)
            rod += a * a
        rod_terms[j, 2] = rod
    return effort, clipped


@_jit_inline
def leader_force_at(forces, b, t, out):
    """f_l(t) of system b from its sinusoids, into ``out`` (d,)."""
    sinusoids_at(t, forces.amplitude[b], forces.omega[b], forces.phase[b], forces.offset[b], out)


@_jit_inline
def leader_force_samples(params, forces, b, t, f_l):
    """f_l at the RK4 stage times t + k h/2, k = 0 .. 2 substeps, into f_l (S, d)."""
    for k in range(f_l.shape[0]):
        leader_force_at(forces, b, t + 0.5 * params.h * k, f_l[k])


@_jit_inline
def feedforward_samples(params, forces, b, t):
    """The f̄_1 the followers feed forward at the stage times (see :mod:`sar_gym.conditions`):
    f_l itself (FF_EXACT), zeros (FF_NONE), or f_l(max(s − dt, 0)) at each stage time s
    (FF_DELAYED; the Python side fills it for a sampled force)."""
    if params.feedforward == FF_EXACT:
        return forces.samples[b]
    ff = forces.ff_samples[b]
    if params.feedforward == FF_NONE:
        ff[:] = 0.0
    elif params.feedforward == FF_DELAYED and not params.sampled_force:
        for k in range(ff.shape[0]):
            leader_force_at(forces, b, max(t + 0.5 * params.h * k - params.dt, 0.0), ff[k])
    return ff


@_jit_inline
def model_row(model, b):
    """System b's :class:`~sar_gym.model.Model` from a batched one (a tree and masses per
    system: the plant's true masses, or the controller's nominal ones)."""
    return Model(model.parents[b], model.order[b], model.m[b], model.inv_m[b], model.lengths[b],
                 model.g, model.dim, model.L_e[b], model.root)


@_jit_inline
def transition(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, trace, work):
    """One control period: ``n_steps`` projected RK4 steps of the kernel (0: only evaluate F and
    λ at the current state)."""
    return kernel.integrate_one(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, max(n_steps, 1),
                                trace, work)


@_jit_inline
def desired(shape, b, lengths, t, Rd3):
    """System b's Q_e,d(t), Q̇_e,d(t), Q̈_e,d(t) into Rd3 (3, n-1, d), with exact derivatives."""
    shape_at(t, lengths, shape.phi0[b], shape.amplitude[b], shape.omega[b], shape.phase[b],
             shape.chi0[b], shape.chi_amplitude[b], shape.chi_phase[b], Rd3[0], Rd3[1], Rd3[2])


@_jit_inline
def observation(model, params, Q, Qdot, Rd3, frame, obs):
    """Per rod j: r_ej/ℓ_j, ṙ_ej/ℓ_j, r_ej,d/ℓ_j, ṙ_ej,d/ℓ_j, r̈_ej,d/ℓ_j (the inputs of
    eq. (proposed_future_control)), clipped to the observation bounds; then the rod's frame
    vector b_j when the action is on it (``params.frame``); then, when the row has room for the
    tree's fields (spec.TREE_FIELDS), the upstream rod's number (edge j = (k, j+1) hangs from
    rod k, the leader when k = 0) and ℓ_j/u_max."""
    parents, lengths = model.parents, model.lengths
    d = Q.shape[1]
    per_rod = obs.shape[0] // lengths.shape[0]
    base = _N_FIELDS * d + (d if params.frame else 0)
    tree = per_rod > base
    omega_max = params.omega_max
    w2 = omega_max * omega_max
    for j in range(lengths.shape[0]):
        i = j + 1
        k = parents[i]
        inv = 1.0 / lengths[j]
        o = per_rod * j
        for a in range(d):
            obs[o + DIRECTION * d + a] = min(max((Q[i, a] - Q[k, a]) * inv, -1.0), 1.0)
            obs[o + RATE * d + a] = min(max((Qdot[i, a] - Qdot[k, a]) * inv, -omega_max),
                                        omega_max)
            obs[o + DESIRED_DIRECTION * d + a] = min(max(Rd3[0, j, a] * inv, -1.0), 1.0)
            obs[o + DESIRED_RATE * d + a] = min(max(Rd3[1, j, a] * inv, -omega_max), omega_max)
            obs[o + DESIRED_ACCELERATION * d + a] = min(max(Rd3[2, j, a] * inv, -w2), w2)
        if params.frame:
            for a in range(d):
                obs[o + _N_FIELDS * d + a] = frame[j, a]
        if tree:
            obs[o + base] = k
            obs[o + base + 1] = lengths[j] / params.u_max


@_jit_inline
def measurements(model, Q, Qdot, Rd3, stat, edge_error, rod_terms):
    """The reward's error terms Σ‖e_c,j‖²/ℓ_j² and Σ‖e_v,j‖²/ℓ_j², the mean squared edge error,
    the rod-length residual max_j |‖r_ej‖ − ℓ_j| and the fastest link's rate, into ``stat``;
    ‖r_ej − r_ej,d‖ into ``edge_error``; each rod's two error terms into rod_terms[j, :2]."""
    parents, lengths = model.parents, model.lengths
    d = Q.shape[1]
    ne = lengths.shape[0]
    track = 0.0
    vel = 0.0
    sq_err = 0.0
    worst = 0.0
    fastest = 0.0
    for j in range(ne):
        i = j + 1
        k = parents[i]
        inv = 1.0 / lengths[j]
        rr = 0.0
        ee = 0.0
        vv = 0.0
        for a in range(d):
            r = Q[i, a] - Q[k, a]
            v = Qdot[i, a] - Qdot[k, a]
            rr += r * r
            ee += (r - Rd3[0, j, a]) ** 2
            vv += v * v
            track += (r * inv - Rd3[0, j, a] * inv) ** 2
            vel += (v * inv - Rd3[1, j, a] * inv) ** 2
        edge_error[j] = np.sqrt(ee)
        sq_err += ee
        worst = max(worst, abs(np.sqrt(rr) - lengths[j]))
        fastest = max(fastest, np.sqrt(vv) * inv)
    stat[TRACKING] = track
    stat[VELOCITY] = vel
    # Each rod's share in a loop of its own: sharing the one above would change how the
    # compiler fuses the sums, and so the reward's last bits.
    for j in range(ne):
        i = j + 1
        k = parents[i]
        inv = 1.0 / lengths[j]
        tj = 0.0
        vj = 0.0
        for a in range(d):
            tj += ((Q[i, a] - Q[k, a]) * inv - Rd3[0, j, a] * inv) ** 2
            vj += ((Qdot[i, a] - Qdot[k, a]) * inv - Rd3[1, j, a] * inv) ** 2
        rod_terms[j, 0] = tj
        rod_terms[j, 1] = vj
    stat[MSE] = sq_err / ne
    stat[RESIDUAL] = worst
    stat[PEAK_OMEGA] = fastest


@_jit_inline
def reward(params, n_edges, stat):
    """r = −(w_c tracking + w_v velocity + w_u effort) / (n−1), into stat[REWARD]."""
    stat[REWARD] = -(params.w_tracking * stat[TRACKING]
                          + params.w_velocity * stat[VELOCITY]
                          + params.w_effort * stat[EFFORT]) / n_edges


@_jit_inline
def terminal(params, status, stat):
    """The step's status: the kernel's failure code, else ANGULAR_SPEED if a link spun faster
    than omega_max, else OK."""
    if status == kernel.OK and not stat[PEAK_OMEGA] <= params.omega_max:
        return ANGULAR_SPEED
    return status


@_jit_inline
def report(plant, params, shape, forces, b, state, out):
    """Desired shape, observation, measurements and f_l at system b's current time."""
    t = state.t[b]
    desired(shape, b, plant.lengths, t, out.Rd3[b])
    observation(plant, params, state.Q[b], state.Qdot[b], out.Rd3[b], state.frame[b], out.obs[b])
    measurements(plant, state.Q[b], state.Qdot[b], out.Rd3[b], out.stat[b], out.edge_error[b],
                 out.rod_terms[b])
    if not params.sampled_force:
        leader_force_at(forces, b, t, out.leader_force[b])


# -- the composed step ----------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", fastmath={"contract"}, nogil=True, _nrt=False)
def step_batch(plant, ctrl, params, shape, forces, state, out, buf, lo, hi):
    """Advance systems lo <= b < hi one control period under ``buf.actions`` (B, n-1, k);
    returns False, changing nothing, if any of their actions is not finite. ``plant`` holds the
    tree and masses of every system (each field with a leading B axis); ``ctrl`` the nominal
    models the force structure compensates, batched the same way. Releases the GIL, so that
    threads can step disjoint ranges of one
    batch at once."""
    actions = buf.actions
    for b in range(lo, hi):
        for j in range(actions.shape[1]):
            for c in range(actions.shape[2]):
                if not np.isfinite(actions[b, j, c]):
                    return False
    ne = actions.shape[1]
    for b in range(lo, hi):
        ins = buf.inputs  # in space the tangential inputs act on the rods' frames, b_j
        inputs = EdgeInputs(ins.mode, ins.w[b], ins.kc[b], ins.kv[b], ins.Rd[b], ins.Rd_dot[b],
                            ins.Rd_ddot[b], state.frame[b])
        effort, clipped = edge_inputs_from_action(params, actions[b], inputs.w, out.rod_terms[b])
        if not params.sampled_force:
            leader_force_samples(params, forces, b, state.t[b], forces.samples[b])
        exo = Exogenous(forces.samples[b], feedforward_samples(params, forces, b, state.t[b]),
                        forces.push[b])
        trace = Trace(buf.trace.Q[b], buf.trace.Qdot[b], buf.trace.F[b], buf.trace.lam[b])
        plant_b = model_row(plant, b)
        status = transition(plant_b, model_row(ctrl, b), inputs, exo, state.Q[b], state.Qdot[b],
                            params.h, params.substeps, trace, buf.work[b])
        if status == kernel.OK:
            state.t[b] += params.dt
        if params.frame:
            transport_frame(trace.Q[0], state.Q[b], plant_b.parents, state.frame[b])
        out.stat[b, EFFORT] = effort
        out.stat[b, SATURATION] = clipped / (ne * actions.shape[2])
        report(plant_b, params, shape, forces, b, state, out)
        reward(params, ne, out.stat[b])
        state.status[b] = terminal(params, status, out.stat[b])
    return True


@_jit
def place(plant, ctrl, params, shape, forces, state, out, buf, b):
    """Report system b at its current state, as at the start of an episode: F and λ of a zero
    action (the leader force and gravity compensation only), the observation, no reward."""
    inputs = kernel.row(buf.inputs, b)
    for j in range(inputs.w.shape[0]):
        for c in range(inputs.w.shape[1]):
            inputs.w[j, c] = 0.0
    t = state.t[b]
    if not params.sampled_force:
        leader_force_samples(params, forces, b, t, forces.samples[b])
    push = forces.push[b]
    push[:] = 0.0  # a push acts only during a step
    exo = Exogenous(forces.samples[b], feedforward_samples(params, forces, b, t), push)
    tr = buf.trace
    trace = Trace(tr.Q[b], tr.Qdot[b], tr.F[b], tr.lam[b])
    no_steps = 0 * params.substeps  # an int64, not the literal 0: one kernel compilation
    plant_b = model_row(plant, b)
    if params.frame:
        init_frame(state.Q[b], plant_b.parents, state.frame[b])
    status = transition(plant_b, model_row(ctrl, b), inputs, exo, state.Q[b], state.Qdot[b],
                        params.h, no_steps, trace, buf.work[b])
    kernel.copy_into(tr.F[b, 1], tr.F[b, 0])  # reported as the end of a step
    for j in range(tr.lam.shape[2]):
        tr.lam[b, 1, j] = tr.lam[b, 0, j]
    for k in range(out.stat.shape[1]):
        out.stat[b, k] = 0.0
    for j in range(out.rod_terms.shape[1]):
        out.rod_terms[b, j, 2] = 0.0
    report(plant_b, params, shape, forces, b, state, out)
    state.status[b] = status
