"""What a sar_gym env exposes, in one place: :class:`SARSpec`.

The single env, the vector env, the SB3 adapter, the baseline controller, the residual option and
the evaluation all read the observation through :class:`ObsLayout`'s *named* fields, the step's
diagnostics through :data:`STAT_COLUMNS`' named columns, and build ``info`` with :func:`info_one` /
:func:`info_batch`; nobody else knows that a rod has ten numbers.

Observation of rod j (paper's edge numbering, Section II): its direction r_ej/ℓ_j, rate ṙ_ej/ℓ_j,
and the desired r_ej,d/ℓ_j, ṙ_ej,d/ℓ_j, r̈_ej,d/ℓ_j (the inputs of eq. (proposed_future_control)),
each a d-vector, at index ``per_rod * j + field * d + a``. With tangential inputs in space the
rod's frame vector b_j follows (:data:`FRAME_FIELD`, d numbers: the inputs push along b_j and
r̂_j × b_j). With ``observe_tree`` (always on for per-episode trees) two scalars follow
(:data:`TREE_FIELDS`): the number of rod j's upstream rod (0 at the leader) and its action scale
ℓ_j/u_max, so that a per-rod policy reads the tree it acts on from the observation alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from sar_gym import kernel

__all__ = [
    "FRAME_FIELD",
    "INFO_KEYS",
    "N_STAT",
    "OBS_FIELDS",
    "STAT_COLUMNS",
    "TERMINATION_REASONS",
    "TREE_FIELDS",
    "ObsLayout",
    "SARSpec",
    "info_batch",
    "info_list",
    "info_one",
]

# The observation's fields per rod, in order (each a d-vector in units of the rod's length).
OBS_FIELDS = ("direction", "rate", "desired_direction", "desired_rate", "desired_acceleration")
DIRECTION, RATE, DESIRED_DIRECTION, DESIRED_RATE, DESIRED_ACCELERATION = range(len(OBS_FIELDS))
# The tree's scalars per rod j, after the fields (``observe_tree``): the paper's number of the rod
# upstream of j (the rod whose head is rod j's tail, 1 .. n-1; 0 when rod j hangs from the leader)
# and ℓ_j/u_max (s²), which turns an acceleration per rod length into the env's action units.
TREE_FIELDS = ("upstream", "action_scale")
# Tangential inputs in space act on each rod's transported frame (step.hpp:transport_frame):
# its first vector b_j (a unit d-vector ⊥ r_ej) is observed after the fields, before the tree's.
FRAME_FIELD = "frame"


# The named columns of the step's per-system diagnostics ``stat`` (B, N_STAT).
STAT_COLUMNS = ("reward", "tracking", "velocity", "effort", "mse", "residual", "peak_omega",
                "saturation")
REWARD, TRACKING, VELOCITY, EFFORT, MSE, RESIDUAL, PEAK_OMEGA, SATURATION = range(8)
N_STAT = len(STAT_COLUMNS)

# Termination codes: the kernel's status codes and the env's own.
ANGULAR_SPEED = 4
COLLISION = 5  # collisions="terminate": a clearance went negative
TERMINATION_REASONS = {
    kernel.NONFINITE: "nonfinite: " + kernel.STATUS_MESSAGES[kernel.NONFINITE],
    kernel.SINGULAR: "singular: " + kernel.STATUS_MESSAGES[kernel.SINGULAR],
    kernel.DIVERGED: "diverged: " + kernel.STATUS_MESSAGES[kernel.DIVERGED],
    ANGULAR_SPEED: "angular_speed: a link spun faster than omega_max",
    COLLISION: "collision",  # Safety-Gymnasium's word, alone, as issue 20 names it
}

# The documented per-step info keys (``termination_reason`` is added on failure).
INFO_KEYS = ("t", "edge_error", "mse", "constraint_residual", "forces", "multipliers",
             "leader_force", "node_positions", "reward_tracking", "reward_velocity",
             "reward_effort", "saturation")


@dataclass(frozen=True)
class ObsLayout:
    """The observation of ``n_edges`` rods in ``dim`` dimensions: one row of ``per_rod`` numbers
    per rod, its fields named by :data:`OBS_FIELDS`, then with ``frame`` the rod's frame vector
    (:data:`FRAME_FIELD`) and with ``tree`` :data:`TREE_FIELDS`."""

    n_edges: int
    dim: int = 2
    tree: bool = False
    frame: bool = False

    @property
    def _base(self) -> int:
        return len(OBS_FIELDS) * self.dim + (self.dim if self.frame else 0)

    @property
    def per_rod(self) -> int:
        """Numbers per rod: 10 in the plane, 15 in space (18 with the frame of tangential
        inputs); 2 more with the tree's fields."""
        return self._base + (len(TREE_FIELDS) if self.tree else 0)

    @property
    def size(self) -> int:
        return self.per_rod * self.n_edges

    def slice(self, name: str) -> slice:
        """The field's slice within one rod's row (a length-1 slice for a tree field)."""
        if name in OBS_FIELDS:
            k = OBS_FIELDS.index(name)
            return slice(k * self.dim, (k + 1) * self.dim)
        if self.frame and name == FRAME_FIELD:
            k = len(OBS_FIELDS) * self.dim
            return slice(k, k + self.dim)
        if self.tree and name in TREE_FIELDS:
            k = self._base + TREE_FIELDS.index(name)
            return slice(k, k + 1)
        names = (OBS_FIELDS + ((FRAME_FIELD,) if self.frame else ())
                 + (TREE_FIELDS if self.tree else ()))
        raise ValueError(f"unknown observation field {name!r}; expected one of {names}")

    def rods(self, obs: NDArray) -> NDArray:
        """``obs`` (..., size) as (..., n_edges, per_rod), a view where possible."""
        obs = np.asarray(obs)
        if obs.shape[-1] != self.size:
            raise ValueError(f"observation must end in {self.size} numbers "
                             f"({self.per_rod} per rod, {self.n_edges} rods), got {obs.shape}")
        return obs.reshape((*obs.shape[:-1], self.n_edges, self.per_rod))

    def field(self, obs: NDArray, name: str) -> NDArray:
        """One field of every rod, (..., n_edges, dim), in units of the rod's length."""
        return self.rods(obs)[..., self.slice(name)]

    def frame_components(self, rows: NDArray, V: NDArray, rods: Any = None) -> NDArray:
        """Vectors V (B, len(rods), d) in space as their components on each rod's frame,
        (V · b_j, V · (r̂_j × b_j)) with b_j the observed "frame" field of ``rows`` (B, size),
        flattened rod by rod (B, 2 len(rods)): the action layout of tangential inputs and of
        joint torques in space; ``rods``: a list of rod indices (None: every rod)."""
        rods = slice(None) if rods is None else rods
        direction = self.field(rows, "direction")[:, rods]
        b1 = self.field(rows, "frame")[:, rods]
        r_hat = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
        b2 = np.cross(r_hat, b1)
        return np.stack([np.sum(V * b1, -1), np.sum(V * b2, -1)], axis=-1).reshape(len(rows), -1)

    def low_high(self, omega_max: float, scale_high: float = 1.0
                 ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """The observation bounds (the env clips to them): ±1 for directions, ±omega_max for
        rates and ±omega_max² for the desired acceleration, ±1 for the frame; with the tree's
        fields, [0, n-1] for the upstream rod and [0, ``scale_high``] for ℓ_j/u_max."""
        w = float(omega_max)
        high = np.repeat(np.array([1.0, w, 1.0, w, w * w] + ([1.0] if self.frame else []),
                                  dtype=np.float32), self.dim)
        low = -high
        if self.tree:
            high = np.r_[high, self.n_edges, scale_high].astype(np.float32)
            low = np.r_[low, 0.0, 0.0].astype(np.float32)
        return np.tile(low, self.n_edges), np.tile(high, self.n_edges)


@dataclass(frozen=True)
class SARSpec:
    """Everything an env of one task exposes, shared by all its faces (``env.unwrapped.sar_spec``).

    Attributes:
        task: the scenario's name.
        obs: the observation layout.
        action_mode: ``"tangential"`` (d - 1 numbers per rod: one in the plane, two on the rod's
            frame in space), ``"projected"`` (d per rod) or ``"joint_torque"`` (d - 1 per
            motor, issue 22).
        lengths: ℓ_j, (n-1,).
        u_max: the edge-input scale, m/s².
        kc, kv: the scenario's controller gains (the paper's 10 and 10).
        dt: the control period, s.
        max_episode_steps: the truncation length, ``round(episode_seconds / dt)``.
        omega_max: the angular-speed limit, rad/s.
        tree_varies: every episode draws a new tree (``RandomTree`` with ``tree_seed=None``);
            then ``lengths`` are the longest a rod can be, and each episode's ℓ_j are in the
            observation (``action_scale`` · u_max).
        root: how the leader is held: ``"free"``, ``"pinned"`` or ``"rail"``.
        actuated_rods: with ``action_mode="joint_torque"``, the rods whose tail joint has a
            motor, in the action's order (then ``u_max`` is the torque scale torque_max, N m).
    """

    task: str
    obs: ObsLayout
    action_mode: str
    lengths: NDArray[np.float64]
    u_max: float
    kc: float
    kv: float
    dt: float
    max_episode_steps: int
    omega_max: float
    tree_varies: bool = False
    root: str = "free"
    actuated_rods: tuple[int, ...] = ()

    @property
    def n_edges(self) -> int:
        return self.obs.n_edges

    @property
    def dim(self) -> int:
        return self.obs.dim

    @property
    def action_shape(self) -> tuple[int, ...]:
        """((d-1)(n-1),) tangential, (d(n-1),) projected, ((d-1) n_motors,) joint torques."""
        if self.action_mode == "joint_torque":
            return ((self.dim - 1) * len(self.actuated_rods),)
        per = self.dim - 1 if self.action_mode == "tangential" else self.dim
        return (per * self.n_edges,)

    @property
    def torque_max(self) -> float:
        """The joint torque scale, N m (``action_mode="joint_torque"``; it is ``u_max``)."""
        if self.action_mode != "joint_torque":
            raise AttributeError("torque_max is the joint-torque scale; this task's action_mode "
                                 f"is {self.action_mode!r} (see u_max)")
        return self.u_max

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, self.action_shape, dtype=np.float32)

    def observation_space(self) -> spaces.Box:
        scale_high = float(np.max(self.lengths)) / self.u_max
        low, high = self.obs.low_high(self.omega_max, np.nextafter(np.float32(scale_high),
                                                                    np.float32(np.inf)))
        return spaces.Box(low, high, dtype=np.float32)


# The per-step info keys added when ``collisions`` is on (Safety-Gymnasium's ``cost`` first).
SAFETY_KEYS = ("cost", "min_clearance", "collisions")
# The min_clearance reported when nothing can touch (no rod pair sharing no node of this
# episode's tree, no obstacle): a finite "far", so that an env never returns inf.
FAR = 1e9


def _safety(batch: Any, index: int | slice) -> dict[str, Any]:
    """The :data:`SAFETY_KEYS` of system ``index`` (or every system), empty when collisions are
    off: cost 1.0 if a clearance was negative at an RK4 substep of the last period, the smallest
    clearance (m) over the period, and the contacts at its end."""
    if batch.contacts is None:
        return {}
    sa = batch.contacts.safety[index]
    if isinstance(index, int):
        return {"cost": float(sa[1]), "min_clearance": min(float(sa[0]), FAR),
                "collisions": int(sa[2])}
    return {"cost": sa[..., 1].copy(), "min_clearance": np.minimum(sa[..., 0], FAR),
            "collisions": sa[..., 2].astype(np.int64)}


def _columns(batch: Any, index: int | slice) -> dict[str, Any]:
    """Views of the :data:`INFO_KEYS` of system ``index`` (an int) or of every system (a slice)
    of a :class:`~sar_gym.envs.batch.SARBatch`: the one place that says where each key lives."""
    out, state, trace = batch.out, batch.state, batch.buf.trace
    st = out.stat[index]
    return {
        "t": state.t[index],
        "edge_error": out.edge_error[index],
        "mse": st[..., MSE],
        "constraint_residual": st[..., RESIDUAL],
        "forces": trace.F[index, 1],
        "multipliers": trace.lam[index, 1],
        "leader_force": out.leader_force[index],
        "node_positions": state.Q[index],
        "reward_tracking": st[..., TRACKING],
        "reward_velocity": st[..., VELOCITY],
        "reward_effort": st[..., EFFORT],
        "saturation": st[..., SATURATION],
        **_safety(batch, index),
    }


def info_one(batch: Any, b: int) -> dict[str, Any]:
    """The documented ``info`` (:data:`INFO_KEYS`) of system b of a
    :class:`~sar_gym.envs.batch.SARBatch`: Python floats and fresh arrays, and
    ``termination_reason`` when the system has failed.

    Written out rather than taken row by row from :func:`_columns` because it runs at every
    step of a single env, where that is 3x slower; tests check that both give the same keys.
    """
    out, state, trace = batch.out, batch.state, batch.buf.trace
    st = out.stat[b].tolist()  # one conversion to Python floats, not eight
    info = {
        "t": state.t.item(b),
        "edge_error": out.edge_error[b].copy(),
        "mse": st[MSE],
        "constraint_residual": st[RESIDUAL],
        "forces": trace.F[b, 1].copy(),
        "multipliers": trace.lam[b, 1].copy(),
        "leader_force": out.leader_force[b].copy(),
        "node_positions": state.Q[b].copy(),
        "reward_tracking": st[TRACKING],
        "reward_velocity": st[VELOCITY],
        "reward_effort": st[EFFORT],
        "saturation": st[SATURATION],
    }
    if batch.contacts is not None:
        info.update(_safety(batch, int(b)))
    status = state.status.item(b)
    if status:
        info["termination_reason"] = TERMINATION_REASONS[status]
    return info


def info_batch(batch: Any) -> dict[str, NDArray]:
    """:data:`INFO_KEYS` of every system as fresh arrays with a leading sub-env axis
    (Gymnasium's vector info, without the ``_key`` masks)."""
    return {k: np.array(v) for k, v in _columns(batch, slice(None)).items()}


def info_list(batch: Any) -> list[dict[str, Any]]:
    """:func:`info_one` of every system (for SB3's list of infos), from one copy of the batch's
    arrays: each dict's arrays are rows of that copy, its scalars Python floats."""
    arrays = info_batch(batch)
    columns = {k: (v.tolist() if v.ndim == 1 else v) for k, v in arrays.items()}
    infos = [{k: columns[k][b] for k in arrays} for b in range(len(arrays["t"]))]
    for b in np.flatnonzero(batch.state.status):
        infos[b]["termination_reason"] = TERMINATION_REASONS[int(batch.state.status[b])]
    return infos
