"""The dynamics of a SAR system (paper, Section III): Theorem 1 and Corollary 1.

:class:`SARSystem` is the array-in/array-out face of the physics. It validates its inputs and calls
the compiled kernel (:mod:`sar_gym.kernel`), so every user of the dynamics shares one
implementation. Every method accepts one configuration, Q of shape (n, d), or a batch (B, n, d).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym import kernel
from sar_gym.graph import Tree
from sar_gym.model import Model, make_model, root_code

__all__ = ["SARSystem"]

Array = NDArray[np.float64]


def _overflow_error(what: str = "Q̇ or F") -> ValueError:
    """The error of a result that overflowed float64 (the kernel's NONFINITE status)."""
    return ValueError(
        f"the dynamics overflowed: {kernel.STATUS_MESSAGES[kernel.NONFINITE]} ({what} is "
        "too large for float64)")


def _finite(X: Array, what: str = "Q̇ or F") -> Array:
    """X itself, or the overflow ValueError of :meth:`SARSystem.accelerations` if X is inf/NaN."""
    if not np.all(np.isfinite(X)):
        raise _overflow_error(what)
    return X


class SARSystem:
    """Point masses on the nodes of an arborescence, joined by massless rods on its edges.

    Args:
        tree: the underlying graph G (node 0 is the leader).
        masses: m_i > 0, shape (n,).
        lengths: l_j > 0, shape (n-1,); rod j joins the tail and head of edge j.
        gravity: g >= 0, acting along -e_d (the last axis points up).
        dim: d, the dimension of the space. The paper is planar (d = 2); the equations hold for
            any d, which the paper names as future work.
        root: how the root (node 0) is held: ``"free"`` (the paper), ``"pinned"`` (fixed where
            it is: a pendulum tree) or ``"rail"`` (it slides along the first axis x only: the
            cart of Section III-A). A constrained axis is one of infinite mass: M_0^-1 =
            P_root / m_0 in Theorem 1, P_root the projection onto the free axes, and the pin's
            or rail's reaction is what that infinite mass absorbs (see :mod:`sar_gym.kernel`).

    Raises:
        ValueError: on non-positive or non-finite masses or lengths, wrong shapes, or a bad tree.
    """

    rod_tolerance: float = 1e-3  # relative; see accelerations()

    def __init__(
        self,
        tree: Tree | list[int],
        masses: ArrayLike,
        lengths: ArrayLike,
        gravity: float = 9.81,
        dim: int = 2,
        root: str = "free",
    ) -> None:
        if not isinstance(tree, Tree):
            tree = Tree(tree)
        self.tree = tree
        n = tree.n_nodes
        m = np.array(masses, dtype=float)
        ell = np.array(lengths, dtype=float)
        if ell.ndim == 0:
            ell = np.full(n - 1, float(ell))
        if m.shape != (n,):
            raise ValueError(f"masses must have shape ({n},) for {n} nodes, got {m.shape}")
        if ell.shape != (n - 1,):
            raise ValueError(f"lengths must have shape ({n - 1},), one per rod, got {ell.shape}")
        if not np.all(np.isfinite(m)) or np.any(m <= 0):
            raise ValueError(f"masses must be finite and > 0, got {m}")
        if not np.all(np.isfinite(ell)) or np.any(ell <= 0):
            raise ValueError(f"lengths must be finite and > 0, got {ell}")
        if not (np.isfinite(gravity) and gravity >= 0):
            raise ValueError(f"gravity must be finite and >= 0, got {gravity}")
        if not isinstance(dim, int | np.integer) or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        root_code(root)  # a ValueError naming the choices
        m.flags.writeable = False
        ell.flags.writeable = False
        self.masses = m
        self.lengths = ell
        self.gravity = float(gravity)
        self.dim = int(dim)
        self.root = root

    @property
    def free_axes(self) -> NDArray[np.bool_]:
        """(d,) True where the root may move: every axis when free, x alone on a rail."""
        if self.root == "free":
            return np.ones(self.dim, dtype=bool)
        return np.arange(self.dim) == 0 if self.root == "rail" else np.zeros(self.dim, bool)

    @cached_property
    def model(self) -> Model:
        """The kernel's immutable record of this system (:class:`sar_gym.model.Model`)."""
        return make_model(self.tree, self.masses, self.lengths, self.gravity, self.dim, self.root)

    # -- constant matrices --------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.tree.n_nodes

    @property
    def n_edges(self) -> int:
        return self.tree.n_edges

    @cached_property
    def M(self) -> Array:
        """M = diagM(m), the constant mass matrix (Section III-D)."""
        return np.diag(self.masses)

    @cached_property
    def G(self) -> Array:
        """G = [0_n  g 1_n], the generalized gravity matrix (n, d) (Section III-D)."""
        G = np.zeros((self.n_nodes, self.dim))
        G[:, -1] = self.gravity
        return G

    @cached_property
    def L_e(self) -> Array:
        """L_e = D^T M^-1 D, the node-weighted edge Laplacian of Theorem 1 (positive definite)."""
        L = self.tree.edge_laplacian(self.model.inv_m)
        L.flags.writeable = False
        return L

    @property
    def total_mass(self) -> float:
        return float(self.masses.sum())

    # -- validation ---------------------------------------------------------------------------
    def _check(self, X: ArrayLike, name: str, rows: int | None = None) -> tuple[Array, bool]:
        """As float array with a batch axis; second value says whether the input was unbatched.

        Here and below the ``_b`` suffix marks such a batched array: ``Q_b``, ``Qdot_b``, ``F_b``
        are Q, Q̇, F of shape (B, n, d).
        """
        rows = self.n_nodes if rows is None else rows
        A = np.asarray(X, dtype=float)
        if A.shape[-2:] != (rows, self.dim) or A.ndim not in (2, 3):
            raise ValueError(
                f"{name} must have shape ({rows}, {self.dim}) or (B, {rows}, {self.dim}), "
                f"got {A.shape}"
            )
        if not np.all(np.isfinite(A)):
            raise ValueError(f"{name} must be finite, got NaN or inf")
        single = A.ndim == 2
        return np.ascontiguousarray(A[None] if single else A), single

    def _states(self, Q: ArrayLike, Qdot: ArrayLike, F: ArrayLike | None = None):
        """(Q_b, Qdot_b, F_b, single): Q, Q̇ and F (zero by default) broadcast to one batch."""
        Q_b, single = self._check(Q, "Q")
        Qdot_b, _ = self._check(Qdot, "Qdot")
        F_b = np.zeros_like(Q_b) if F is None else self._check(F, "F")[0]
        B = max(len(Q_b), len(Qdot_b), len(F_b))
        shape = (B, self.n_nodes, self.dim)
        try:
            Q_b, Qdot_b, F_b = (np.ascontiguousarray(np.broadcast_to(X, shape))
                                for X in (Q_b, Qdot_b, F_b))
        except ValueError:
            raise ValueError(
                f"batch sizes of Q, Qdot and F differ: {len(Q_b)}, {len(Qdot_b)}, {len(F_b)}"
            ) from None
        return Q_b, Qdot_b, F_b, single and B == 1

    # -- Section III ---------------------------------------------------------------------------
    def edge_coordinates(self, Q: ArrayLike) -> Array:
        """Q_e = D^T Q, eq. (Qe): row j is r_ej. Also maps Q̇ to Q̇_e."""
        Q_b, single = self._check(Q, "Q")
        Qe = self.tree.edge_coordinates(Q_b)
        return Qe[0] if single else Qe

    def check_on_constraints(self, Q: Array, Qdot: Array | None = None) -> None:
        """Raise ValueError unless every rod is within ``rod_tolerance`` (relative) of its
        length, eq. (hol), and, given Qdot, no rod stretches: |r_ej · ṙ_ej| / ℓ_j² within
        ``rod_tolerance`` × max(1, the fastest rod's rate), eq. (vel_const). Q, Qdot: (..., n, d).
        """
        Qe = self.edge_coordinates(Q)
        if Qdot is not None:
            self.check_root_velocity(Qdot)
        off = np.abs(np.linalg.norm(Qe, axis=-1) / self.lengths - 1.0)
        if np.any(off > self.rod_tolerance):
            raise ValueError(
                f"Q is off the rod constraints: a rod is {100 * off.max():.3g}% off its length "
                f"(tolerance {100 * self.rod_tolerance:g}%); every |r_ej| must equal l_j "
                "(eq. (hol))"
            )
        if Qdot is None:
            return
        Qe_dot = self.edge_coordinates(Qdot)
        radial = np.abs(np.sum(Qe * Qe_dot, axis=-1)) / self.lengths**2
        scale = max(1.0, float(np.max(np.linalg.norm(Qe_dot, axis=-1) / self.lengths)))
        if np.any(radial > self.rod_tolerance * scale):
            raise ValueError(
                f"Qdot stretches a rod at {radial.max():.3g} rad/s; every r_ej . rdot_ej must "
                "be 0 (eq. (vel_const))")

    def check_root_velocity(self, Qdot: ArrayLike) -> None:
        """Raise ValueError if a pinned or railed root moves along a held axis (a moving pin or
        rail would be another robot); Qdot (..., n, d)."""
        if self.root == "free":
            return
        held = np.abs(np.asarray(Qdot, dtype=float)[..., 0, ~self.free_axes])
        if np.any(held > 0.0):
            held_as = "on a rail" if self.root == "rail" else self.root
            raise ValueError(f"the root is {held_as}: its velocity along the held axes "
                             f"must be 0, got {held.max():.3g} m/s")

    def accelerations(
        self, Q: ArrayLike, Qdot: ArrayLike, F: ArrayLike | None = None
    ) -> tuple[Array, Array]:
        """Theorem 1: returns (Q̈, lambda).

        lambda = (L_e ⊙ Q_e Q_e^T)^-1 diagV(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T)   (eq. (Lambda))
        Q̈ = -M^-1 L_w Q + M^-1 F - G, L_w = D Lambda D^T                    (eq. (consensus))

        F defaults to zero (the passive system). Q must be on or near the constraint manifold:
        a rod more than ``rod_tolerance`` (relative) off its length, or of zero length, raises a
        ValueError rather than returning the dynamics of a different robot.
        """
        Q_b, Qdot_b, F_b, single = self._states(Q, Qdot, F)
        self.check_on_constraints(Q_b)
        self.check_root_velocity(Qdot_b)
        B = Q_b.shape[0]
        Qddot = np.empty_like(Q_b)
        lam = np.empty((B, self.n_edges))
        status = np.empty(B, dtype=np.int64)
        kernel.accelerations(self.model, Q_b, Qdot_b, F_b, Qddot, lam, status)
        if np.any(status != kernel.OK):
            raise ValueError(f"cannot solve for lambda: {kernel.STATUS_MESSAGES[kernel.SINGULAR]}")
        if not (np.all(np.isfinite(Qddot)) and np.all(np.isfinite(lam))):
            raise _overflow_error()
        return (Qddot[0], lam[0]) if single else (Qddot, lam)

    def multipliers(self, Q: ArrayLike, Qdot: ArrayLike, F: ArrayLike | None = None) -> Array:
        """lambda of eq. (Lambda), the rod tensions over their lengths (lambda_j l_j is a force)."""
        return self.accelerations(Q, Qdot, F)[1]

    def edge_accelerations(
        self, Q: ArrayLike, Qdot: ArrayLike, F: ArrayLike | None = None
    ) -> Array:
        """Corollary 1, eq. (edge): Q̈_e = -L_e Lambda Q_e + D^T M^-1 F.

        With a constrained root the root's reaction adds to it; then this is D^T Q̈."""
        if self.root != "free":
            Qddot = self.accelerations(Q, Qdot, F)[0]
            return self.tree.edge_coordinates(Qddot)
        Q_b, Qdot_b, F_b, single = self._states(Q, Qdot, F)
        lam = np.atleast_2d(self.multipliers(Q_b, Qdot_b, F_b))
        Qe = self.edge_coordinates(Q_b)
        MinvF = F_b * self.model.inv_m[:, None]
        DtMinvF = self.tree.edge_coordinates(MinvF)
        with np.errstate(over="ignore", invalid="ignore"):  # checked by _finite
            Qe_ddot = _finite(-np.einsum("jk,bk,bkd->bjd", self.L_e, lam, Qe) + DtMinvF)
        return Qe_ddot[0] if single else Qe_ddot

    def constraint_forces(
        self, Q: ArrayLike, Qdot: ArrayLike, F: ArrayLike | None = None
    ) -> Array:
        """Gamma = L_w Q = D Lambda D^T Q, eq. (Gamma_thm): the rods' forces on the nodes."""
        Q_b, Qdot_b, F_b, single = self._states(Q, Qdot, F)
        lam = np.atleast_2d(self.multipliers(Q_b, Qdot_b, F_b))
        D = self.tree.incidence
        with np.errstate(over="ignore", invalid="ignore"):  # checked by _finite
            Gamma = _finite(np.einsum("ij,bj,bjd->bid", D, lam, self.edge_coordinates(Q_b)))
        return Gamma[0] if single else Gamma

    # -- joint torques (issue 22) ------------------------------------------------------------
    @cached_property
    def joints(self) -> NDArray[np.int64]:
        """The rods whose tail carries a joint that a motor can drive, in rod order: every rod
        when the root is pinned or on a rail (a root rod's motor pushes on the ground or the
        cart), every rod but the first one leaving the root when it is free (nothing is upstream
        of it: the other root rods' motors push on it instead)."""
        rods = np.arange(self.n_edges, dtype=np.int64)
        if self.root == "free":
            rods = rods[rods != int(np.flatnonzero(self.tree.parents[1:] == 0)[0])]
        rods.flags.writeable = False
        return rods

    @property
    def joint_torque_shape(self) -> tuple[int, ...]:
        """The shape of tau in :meth:`joint_forces`: (n_joints,) in the plane, (n_joints, d) in
        space, one row per rod of :attr:`joints`."""
        nj = len(self.joints)
        return (nj,) if self.dim == 2 else (nj, self.dim)

    def joint_forces(self, Q: ArrayLike, tau: ArrayLike) -> Array:
        """The node forces F (n, d) of joint torques tau (:attr:`joint_torque_shape`), or a batch.

        The motor of rod j = (a → b) sits at its tail a, the joint it shares with the rod
        upstream. Its torque τ_j acts +τ_j on rod j and −τ_j on the rod upstream: the parent rod
        (the one whose head is a); at a free root the first rod leaving the root; at a pinned or
        railed root the ground or the cart's base (nothing in the tree). A couple τ on a rod of
        direction r = q_b − q_a is the force pair ±(τ × r)/|r|² at b and a, of torque
        r × f = τ for τ ⊥ r: in the plane f = τ (−r_y, r_x)/|r|², so τ > 0 turns the rod
        counter-clockwise, from x toward y. A rod of point masses takes no torque about its own
        axis, so in space the part of τ_j along rod j, and of −τ_j along the rod upstream, does
        nothing (a spin of a massless rod: MuJoCo's ball joints with point masses agree).

        Internal torques (all but a held root's) exert no net force, and in the plane no net
        torque: the total momentum and angular momentum are unchanged.

        Raises:
            ValueError: on a wrong shape of Q or tau, or a value that is not finite.
        """
        Q_b, single = self._check(Q, "Q")
        shape = self.joint_torque_shape
        t = np.asarray(tau, dtype=float)
        batched = t.shape[1:] == shape and t.ndim == len(shape) + 1
        if not (t.shape == shape or batched) or (batched and len(Q_b) not in (1, len(t))):
            raise ValueError(f"tau must have shape {shape} (one torque per joint, at the tails of "
                             f"rods {self.joints.tolist()}) or (B, *{shape}) with Q's batch, "
                             f"got {t.shape} for Q of shape {np.shape(Q)}")
        if not np.all(np.isfinite(t)):
            raise ValueError("tau must be finite, got NaN or inf")
        if np.any(np.sum(self.tree.edge_coordinates(Q_b) ** 2, axis=-1) == 0.0):
            raise ValueError("Q has a rod of zero length, which no couple can turn (its force "
                             "pair is τ × r / |r|²): every |r_ej| must be > 0")
        t_b = t if batched else t[None]
        B = max(len(Q_b), len(t_b))
        single = single and not batched
        Q_b = np.ascontiguousarray(np.broadcast_to(Q_b, (B, *Q_b.shape[1:])))
        per_rod = np.zeros((B, self.n_edges, self.dim))  # the kernel's layout: a row per rod
        if self.dim == 2:
            per_rod[:, self.joints, 0] = t_b
        else:
            per_rod[:, self.joints, :] = t_b
        F = np.empty_like(Q_b)
        kernel.joint_forces(self.model, Q_b, per_rod, F)
        return F[0] if single else F

    def energy(self, Q: ArrayLike, Qdot: ArrayLike) -> Array | float:
        """Total energy: kinetic 1/2 sum m_i |q̇_i|^2 plus gravity's sum m_i g y_i.

        Raises:
            ValueError: as :meth:`accelerations` does, if the energy overflows float64.
        """
        Q_b, Qdot_b, _, single = self._states(Q, Qdot)
        with np.errstate(over="ignore", invalid="ignore"):  # checked by _finite
            E = _finite(0.5 * np.einsum("i,bid->b", self.masses, Qdot_b**2) + self.gravity * (
                Q_b[..., -1] @ self.masses
            ), "Q̇ or Q")
        return float(E[0]) if single else E

    def constraint_residual(self, Q: ArrayLike) -> Array | float:
        """max_j | |r_ej| - l_j |, how far Q is from the constraints h_j = 0 of eq. (hol)."""
        Q_b, single = self._check(Q, "Q")
        r = np.linalg.norm(self.edge_coordinates(Q_b), axis=-1)
        res = np.max(np.abs(r - self.lengths), -1)
        return float(res[0]) if single else res

    def J(self, Q: ArrayLike) -> Array:
        """J = L_e ⊙ Q_e Q_e^T, the matrix of eq. (Lambda) (positive definite, Theorem 1).

        With a constrained root, J_jk = Σ_i D_ij D_ik r_jᵀ M_i^-1 r_k with M_0^-1 = P_root/m_0:
        the root's share of rods j, k hanging from it loses its held axes."""
        Qe = self.edge_coordinates(Q)
        J = self.L_e * (Qe @ np.swapaxes(Qe, -1, -2))
        if self.root != "free":
            at_root = (self.tree.parents[1:] == 0).astype(float)
            held = Qe[..., ~self.free_axes]
            J = J - (at_root[:, None] * at_root[None, :] / self.masses[0]
                     * (held @ np.swapaxes(held, -1, -2)))
        return J

    def min_eig_J(self, Q: ArrayLike) -> Array | float:
        """sigma(J), the smallest eigenvalue of J, which bounds the residual field (eq. (bound))."""
        ev = np.linalg.eigvalsh(self.J(Q))[..., 0]
        return float(ev) if np.ndim(ev) == 0 else ev

    def __repr__(self) -> str:
        return (
            f"SARSystem({self.tree!r}, masses={self.masses.tolist()}, "
            f"lengths={self.lengths.tolist()}, gravity={self.gravity}, dim={self.dim}"
            + (f", root={self.root!r})" if self.root != "free" else ")")
        )
