"""Analytic baselines for joint-torque actuation (issue 22): :class:`TorqueMappedController` and
:class:`ComputedTorqueController`.

Both read only the observation, as :class:`~sar_gym.baselines.DecentralizedController` does, and
both lean on the one physics kernel: the paper's edge law (eq. (proposed_future_control),
``kernel.edge_inputs`` in LAW mode), its force structure (eq. (proposed_controller),
``kernel.recursive_forces``), the joint couples (:meth:`SARSystem.joint_forces`) and Theorem 1
(:meth:`SARSystem.accelerations`). Nothing here writes an equation of motion.

The common fact both use: Theorem 1 makes Q̈ affine in the node forces F,

    Q̈(F) = A F + c,    c = Q̈(0) (gravity and the rods' centripetal tensions),

because λ of eq. (Lambda) is affine in F and eq. (consensus) is affine in F and λ; and the joint
couples F = B τ are linear in τ (:meth:`SARSystem.joint_forces`). So the acceleration that a unit
torque on one joint axis adds, the column (A B)_i = Q̈(B e_i) − Q̈(0), is exact (no linearisation),
and one batched call of :meth:`SARSystem.accelerations` gives every column at once.

Theorem 1 depends on the state only through the edge coordinates Q_e, Q̇_e (λ is a function of
Q_e, Q̇_e and F; Q̈ = −M⁻¹ D Λ Q_e + M⁻¹ F − G), so the node positions are rebuilt from the
observed rods with node 0 at the origin and the node velocities with the root at rest (a pinned
root is at rest; a railed root's x-velocity does not enter Theorem 1 either, which
``tests/test_torque_control.py`` checks).

Actions: entry i is the motor at the tail of rod ``actuated_rods[i]``, τ / torque_max clipped to
[−1, 1]; in space two numbers per joint on the rod's frame b_j (observation field "frame"),
a0 = τ_j · b_j / torque_max and a1 = τ_j · (r̂_j × b_j) / torque_max.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym import kernel
from sar_gym.baselines import LAW_FIELDS, ObservationPolicy, law_edge_inputs
from sar_gym.dynamics import SARSystem
from sar_gym.envs.spec import ObsLayout, SARSpec

__all__ = ["ComputedTorqueController", "TorqueMappedController"]

Array = NDArray[np.float64]

def _perp_basis(Qe: Array) -> Array:
    """(..., n-1, d-1, d): an orthonormal basis of the torques that act on each rod, the
    directions ⊥ r_j (a torque along a rod of point masses does nothing). In the plane the one
    "direction" is the scalar torque itself, 1."""
    d = Qe.shape[-1]
    if d == 2:
        return np.ones((*Qe.shape[:-1], 1, 1))
    r_hat = Qe / np.linalg.norm(Qe, axis=-1, keepdims=True)
    # the axis least aligned with the rod gives a well-conditioned first vector
    axis = np.eye(d)[np.argmin(np.abs(r_hat), axis=-1)]
    e1 = np.cross(r_hat, axis)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return np.stack([e1, np.cross(r_hat, e1)], axis=-2)


_C = TypeVar("_C", bound="_JointTorqueController")


class _JointTorqueController(ObservationPolicy):
    """What both controllers share: the system, the motors, the gains, the law's U, the affine
    map τ → Q̈ and the observation's parsing (see the module docstring)."""

    def __init__(self, env: Any, kc: float | ArrayLike | None = None,
                 kv: float | ArrayLike | None = None) -> None:
        base = getattr(env, "unwrapped", env)
        spec = getattr(base, "sar_spec", None)
        if not isinstance(spec, SARSpec):
            raise ValueError(f"expected a sar_gym environment, got {env!r}")
        if spec.action_mode != "joint_torque":
            raise ValueError(f"{type(self).__name__} needs action_mode='joint_torque', got "
                             f"{spec.action_mode!r}")
        if spec.tree_varies:
            raise ValueError(f"{type(self).__name__} needs a fixed tree (its masses are the "
                             "task's), got a task whose tree varies per episode")
        system = getattr(getattr(getattr(base, "config", None), "scenario", None), "system",
                         None)
        if not isinstance(system, SARSystem):
            raise ValueError(f"cannot find the env's SARSystem (env.unwrapped.config.scenario"
                             f".system) on {env!r}")
        self._setup(system, tuple(int(j) for j in spec.actuated_rods), float(spec.u_max),
                    spec.kc if kc is None else kc, spec.kv if kv is None else kv, spec.obs)
        self.spec: SARSpec | None = spec

    @classmethod
    def from_system(cls: type[_C], system: SARSystem, kc: float | ArrayLike,
                    kv: float | ArrayLike, actuated_rods: ArrayLike | None = None,
                    torque_max: float = 1.0, obs: ObsLayout | None = None) -> _C:
        """The controller of ``system`` without an env.

        Args:
            system: the plant, whose masses the law compensates and whose joints take torques.
            kc, kv: the gains k_c, k_v (scalars or one per rod).
            actuated_rods: the rods whose tail joint has a motor, in action order; every one of
                ``system.joints`` by default.
            torque_max: the action scale, N m.
            obs: the observation layout :meth:`predict` reads; by default the joint-torque env's
                (with the frame field in space).
        """
        self = cls.__new__(cls)
        rods = system.joints if actuated_rods is None else actuated_rods
        layout = ObsLayout(system.n_edges, system.dim, frame=system.dim == 3) if obs is None \
            else obs
        self._setup(system, tuple(int(j) for j in np.asarray(rods).ravel()), float(torque_max),
                    kc, kv, layout)
        self.spec = None
        return self

    def _setup(self, system: SARSystem, actuated_rods: tuple[int, ...], torque_max: float,
               kc: Any, kv: Any, layout: ObsLayout) -> None:
        if layout.n_edges != system.n_edges or layout.dim != system.dim:
            raise ValueError(f"the observation layout ({layout.n_edges} rods, d={layout.dim}) "
                             f"is not the system's ({system.n_edges} rods, d={system.dim})")
        if system.dim == 3 and not layout.frame:
            raise ValueError("joint torques in space act on each rod's frame: the observation "
                             "must carry the 'frame' field")
        joints = system.joints.tolist()
        bad = [j for j in actuated_rods if j not in joints]
        if bad or len(set(actuated_rods)) != len(actuated_rods):
            raise ValueError(f"actuated_rods must be distinct rods of system.joints {joints}, "
                             f"got {list(actuated_rods)}")
        if not (np.isfinite(torque_max) and torque_max > 0):
            raise ValueError(f"torque_max must be finite and > 0, got {torque_max}")
        self.system = system
        self.n_edges = system.n_edges
        self.dim = system.dim
        self.lengths = np.array(system.lengths)
        self.actuated_rods = actuated_rods
        # position of each actuated rod in system.joints (tau's first axis)
        self._joint_index = np.array([joints.index(j) for j in actuated_rods], dtype=np.int64)
        self.torque_max = torque_max
        self.kc = self._gain("kc", kc)
        self.kv = self._gain("kv", kv)
        self.layout = layout
        self.observation_size = layout.size

    # -- array level ---------------------------------------------------------------------------
    def _edge_arrays(self, *arrays: ArrayLike) -> list[Array]:
        out = []
        for name, X in zip(LAW_FIELDS, arrays, strict=True):
            A = np.asarray(X, dtype=float)
            if A.ndim != 3 or A.shape[1:] != (self.n_edges, self.dim):
                raise ValueError(f"{name} must have shape (B, {self.n_edges}, {self.dim}), got "
                                 f"{A.shape}")
            if not np.all(np.isfinite(A)):
                raise ValueError(f"{name} must be finite")
            out.append(np.ascontiguousarray(A))
        if len({len(A) for A in out}) != 1:
            raise ValueError(f"batch sizes differ: {[len(A) for A in out]}")
        return out

    def edge_law(self, Qe: ArrayLike, Qe_dot: ArrayLike, Rd: ArrayLike, Rd_dot: ArrayLike,
                 Rd_ddot: ArrayLike) -> Array:
        """U (B, n-1, d) of eq. (proposed_future_control), u_j = P_j(−k_c e_c,j − k_v e_v,j +
        r̈_ej,d), by the kernel's own edge law. Every argument is (B, n-1, d), in metres."""
        return law_edge_inputs(*self._edge_arrays(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot), self.kc,
                               self.kv, self.lengths)

    def law_forces(self, U: ArrayLike) -> Array:
        """F_law = M(G + Hᵀ U) (B, n, d), eq. (proposed_controller) with f_l = 0, by the kernel's
        recursive follower law (the force structure the paper's controller applies)."""
        U = np.ascontiguousarray(U, dtype=float)
        F = np.empty((len(U), self.system.n_nodes, self.dim))
        kernel.recursive_forces(self.system.model, U, np.zeros((len(U), self.dim)), F)
        return F

    def nodes(self, Qe: ArrayLike, Qe_dot: ArrayLike) -> tuple[Array, Array]:
        """(Q, Q̇) (B, n, d) from the edge coordinates: node 0 at the origin and at rest."""
        tree = self.system.tree
        return tree.nodes_from_edges(Qe), tree.nodes_from_edges(Qe_dot)

    def torque_columns(self, Qe: ArrayLike) -> Array:
        """(B, k, *joint_torque_shape): the unit torques the motors can apply, k = (number of
        actuated joints)·(d−1); in space an orthonormal pair ⊥ r_j per joint (the span is what
        matters, and an orthonormal basis keeps least squares' minimum-norm choice basis-free).
        """
        Qe = np.asarray(Qe, dtype=float)
        B, na, d = len(Qe), len(self.actuated_rods), self.dim
        shape = self.system.joint_torque_shape
        basis = _perp_basis(Qe[:, list(self.actuated_rods)])  # (B, na, d-1, d or 1)
        cols = np.zeros((B, na, d - 1, *shape))
        for i, jx in enumerate(self._joint_index):
            if d == 2:
                cols[:, i, 0, jx] = 1.0
            else:
                cols[:, i, :, jx, :] = basis[:, i]
        return cols.reshape(B, na * (d - 1), *shape)

    def affine_map(self, Qe: ArrayLike, Qe_dot: ArrayLike, F: ArrayLike | None = None
                   ) -> tuple[Array, Array, Array, Array | None]:
        """Theorem 1's Q̈ = A F + c restricted to the motors, from one batched call of
        :meth:`SARSystem.accelerations`.

        Returns:
            (c, AB, columns, AF): c = Q̈(0) (B, n, d); AB (B, k, n, d), row i the acceleration
            of unit torque i, Q̈(B e_i) − Q̈(0); the unit torques (:meth:`torque_columns`); and,
            given extra forces F (B, n, d), A F = Q̈(F) − Q̈(0) (else None).
        """
        Qe = np.asarray(Qe, dtype=float)
        Q, Qdot = self.nodes(Qe, Qe_dot)
        B, n, d = Q.shape
        cols = self.torque_columns(Qe)
        k = cols.shape[1]
        Fcols = self.system.joint_forces(np.repeat(Q, k, axis=0),
                                         cols.reshape(B * k, *cols.shape[2:]))
        parts = [np.zeros((B, 1, n, d)), Fcols.reshape(B, k, n, d)]
        if F is not None:
            parts.append(np.asarray(F, dtype=float).reshape(B, 1, n, d))
        Fall = np.concatenate(parts, axis=1)
        m = Fall.shape[1]
        Qddot, _ = self.system.accelerations(np.repeat(Q, m, axis=0), np.repeat(Qdot, m, axis=0),
                                           Fall.reshape(B * m, n, d))
        Qddot = Qddot.reshape(B, m, n, d)
        c = Qddot[:, 0]
        AB = Qddot[:, 1:k + 1] - c[:, None]
        AF = Qddot[:, k + 1] - c if F is not None else None
        return c, AB, cols, AF

    def _combine(self, cols: Array, coef: Array) -> Array:
        """τ (B, *joint_torque_shape) = Σ_i coef_i · column_i."""
        return np.einsum("bk,bk...->b...", coef, cols)

    def torques(self, Qe: ArrayLike, Qe_dot: ArrayLike, Rd: ArrayLike, Rd_dot: ArrayLike,
                Rd_ddot: ArrayLike) -> Array:
        """τ (B, *system.joint_torque_shape), N m, zero at the joints without a motor."""
        raise NotImplementedError

    # -- observation level ---------------------------------------------------------------------
    def state(self, obs: ArrayLike) -> list[Array]:
        """(Q_e, Q̇_e, R_d, Ṙ_d, R̈_d), each (B, n-1, d) in metres, from observations (B, size):
        each field times its rod's ℓ_j."""
        o = self.layout.rods(np.asarray(obs, dtype=float).reshape(-1, self.observation_size))
        ell = self.lengths[:, None]
        Qe, Qe_dot, *desired = (o[..., self.layout.slice(f)] for f in LAW_FIELDS)
        # a noisy (obs_noise) or float32 direction is not a unit vector, nor its rate ⊥ to it:
        # put the rod back on its length and take the rate's part that keeps it there, the state
        # Theorem 1 is defined on (the kernel refuses a rod off its length)
        Qe = Qe / np.linalg.norm(Qe, axis=-1, keepdims=True)
        Qe_dot = Qe_dot - np.sum(Qe_dot * Qe, axis=-1, keepdims=True) * Qe
        return [np.ascontiguousarray(x * ell) for x in (Qe, Qe_dot, *desired)]

    def actions(self, obs: ArrayLike) -> NDArray[np.float32]:
        """The env action (B, len(actuated_rods)·(d−1)) of :meth:`torques`: τ_j / torque_max in
        the plane, (τ_j · b_j, τ_j · (r̂_j × b_j)) / torque_max on the rod's frame in space,
        clipped to [−1, 1]."""
        rows = np.asarray(obs, dtype=float).reshape(-1, self.observation_size)
        tau = self.torques(*self.state(rows))[:, self._joint_index]
        a = (tau if self.dim == 2
             else self.layout.frame_components(rows, tau, list(self.actuated_rods)))
        return np.clip(a / self.torque_max, -1.0, 1.0).astype(np.float32)


class TorqueMappedController(_JointTorqueController):
    """The paper's law mapped onto joint torques: the accelerations closest to the law's.

    The law (eq. (proposed_future_control) for U, eq. (proposed_controller) with f_l = 0 for the
    forces F_law = M(G + Hᵀ U)) would move the nodes with Q̈(F_law) = A F_law + c; joint torques
    move them with A B τ + c (Theorem 1). τ minimises the kinetic-energy metric of the difference,

        τ = argmin_τ || M^{1/2} (A B τ − A F_law) ||₂,

    over the actuated joints only (a passive joint's torque is zero), by ``np.linalg.lstsq`` per
    system (the minimum-norm τ where the columns are dependent). On a fully actuated pinned tree
    every Q̈ that keeps the rods rigid is reachable, and the residual is zero; with passive joints,
    a rail or a free root (whose centre of mass internal torques cannot move), it is not.

    Args:
        env: a sar_gym env with ``action_mode="joint_torque"`` on a fixed tree (single or
            vector, wrapped or not), read for its system, motors, torque_max and gains.
        kc, kv: the gains (scalars or one per rod); the scenario's by default.

    ``predict(obs)`` works on one observation or a batch and returns ``(actions, None)``.
    """

    def solve(self, Qe: ArrayLike, Qe_dot: ArrayLike, Rd: ArrayLike, Rd_dot: ArrayLike,
              Rd_ddot: ArrayLike) -> tuple[Array, Array, Array]:
        """(τ, Q̈ under τ, Q̈ of the law), batched, for the arguments of :meth:`torques`."""
        U = self.edge_law(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)
        c, AB, cols, AF = self.affine_map(Qe, Qe_dot, self.law_forces(U))
        assert AF is not None
        w = np.sqrt(self.system.masses)[None, :, None]  # M^{1/2}, per node and axis
        coef = np.empty(AB.shape[:2])
        for b in range(len(AB)):
            A = (AB[b] * w).reshape(AB.shape[1], -1).T
            coef[b] = np.linalg.lstsq(A, (AF[b] * w).ravel(), rcond=None)[0]
        return (self._combine(cols, coef), c + np.einsum("bk,bk...->b...", coef, AB),
                c + AF)

    def torques(self, Qe: ArrayLike, Qe_dot: ArrayLike, Rd: ArrayLike, Rd_dot: ArrayLike,
                Rd_ddot: ArrayLike) -> Array:
        """τ (B, *system.joint_torque_shape), N m, zero at the joints without a motor, for the
        rods' state and desired motion, each (B, n-1, d) in metres."""
        return self.solve(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)[0]


class ComputedTorqueController(_JointTorqueController):
    """Inverse dynamics through Theorem 1 on a pinned or railed root: the joint torques whose
    edge accelerations follow the paper's law exactly where the motors allow.

    The law asks every rod for the tangential acceleration u_j = P_j(r̈_ej,d − k_c e_c,j −
    k_v e_v,j) (eq. (proposed_future_control), e_c = r − r_d, e_v = ṙ − ṙ_d); the radial part
    of r̈_ej is fixed by the rod, −|ṙ_ej|² r_ej / ℓ_j². With Q̈ = A B τ + c (Theorem 1) the
    tangential edge accelerations P_j (Dᵀ Q̈)_j are affine in τ, so τ solves

        P_j (Dᵀ (A B τ + c))_j = u_j   for every rod j,

    exactly when the joints are all actuated (then this is the computed-torque law of a fixed-base
    arm, written in the graph's coordinates), and in the least-squares sense (summed over rods,
    minimum-norm τ) when some are passive.

    Args:
        env: a sar_gym env with ``action_mode="joint_torque"`` and root ``"pinned"`` or
            ``"rail"`` on a fixed tree.
        kc, kv: the gains (scalars or one per rod); the scenario's by default.

    Raises:
        ValueError: for a free root: internal torques cannot move the centre of mass, so the
            edge accelerations alone do not fix the motion (use :class:`TorqueMappedController`).
    """

    def _setup(self, system: SARSystem, *args: Any) -> None:
        if system.root not in ("pinned", "rail"):
            raise ValueError(f"ComputedTorqueController needs a pinned or railed root, got root "
                             f"{system.root!r} (use TorqueMappedController for a free root)")
        super()._setup(system, *args)

    def solve(self, Qe: ArrayLike, Qe_dot: ArrayLike, Rd: ArrayLike, Rd_dot: ArrayLike,
              Rd_ddot: ArrayLike) -> tuple[Array, Array, Array]:
        """(τ, the tangential edge accelerations P_j (Dᵀ Q̈)_j under τ, U), batched, each
        acceleration (B, n-1, d)."""
        Qe = np.asarray(Qe, dtype=float)
        U = self.edge_law(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)
        c, AB, cols, _ = self.affine_map(Qe, Qe_dot)
        # P_j with |r_ej|² for ℓ_j², as the kernel's law applies it
        P = np.eye(self.dim) - Qe[..., :, None] * Qe[..., None, :] / np.sum(
            Qe**2, axis=-1)[..., None, None]
        edge = self.system.tree.edge_coordinates

        def tangential(Qddot: Array) -> Array:
            return np.einsum("...jab,...jb->...ja", P if Qddot.ndim == 3 else P[:, None],
                             edge(Qddot))

        Pc, PAB = tangential(c), tangential(AB)
        coef = np.empty(AB.shape[:2])
        for b in range(len(AB)):
            coef[b] = np.linalg.lstsq(PAB[b].reshape(AB.shape[1], -1).T,
                                      (U[b] - Pc[b]).ravel(), rcond=None)[0]
        return self._combine(cols, coef), Pc + np.einsum("bk,bk...->b...", coef, PAB), U

    def torques(self, Qe: ArrayLike, Qe_dot: ArrayLike, Rd: ArrayLike, Rd_dot: ArrayLike,
                Rd_ddot: ArrayLike) -> Array:
        """τ (B, *system.joint_torque_shape), N m, zero at the joints without a motor, for the
        rods' state and desired motion, each (B, n-1, d) in metres."""
        return self.solve(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)[0]
