"""The records the kernel reads: a system's :class:`Model` and its :class:`EdgeInputs`.

Both are immutable named tuples of arrays and scalars, so the compiled kernel (sar_gym._core)
checks a record once and takes it whole instead of a run of positional constants. A record is
built once (:attr:`sar_gym.SARSystem.model`) and passed whole; the plant and the controller each
take one, so a controller whose model differs from the plant's is one more argument, not a second
copy of anything.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from sar_gym.graph import Tree

__all__ = ["JOINT_TORQUE", "LAW", "PASSIVE", "PROJECTED", "ROOTS", "ROOT_FREE", "ROOT_PINNED",
           "ROOT_RAIL", "TANGENTIAL", "EdgeInputs", "Exogenous", "Model", "Trace", "edge_inputs",
           "exogenous", "root_code"]

Array = NDArray[np.float64]

# How the edge inputs U are formed (EdgeInputs.mode); see _native/integrate.hpp:edge_inputs_one.
LAW, TANGENTIAL, PROJECTED, PASSIVE, JOINT_TORQUE = 0, 1, 2, 3, 4
# Up to this many rods the kernel solves with a dense Cholesky of J (it keeps L_e in the model);
# beyond it with the O(n) tree elimination. Measured: the dense path is 20-40% faster at 2-10 rods
# and 3-4x slower at 40.
DENSE_MAX_EDGES = 10
# How the root (node 0, the leader) is held (Model.root): free (the paper), pinned (a pendulum
# tree) or on a rail along the first axis x (the cart of Section III-A). A constrained axis is an
# axis of infinite mass: the root's inverse mass M_0^-1 = P_root / m_0 with P_root the diagonal
# projection onto the free axes; see kernel.tree_factor.
ROOTS = ("free", "pinned", "rail")
ROOT_FREE, ROOT_PINNED, ROOT_RAIL = range(3)


def root_code(root: str) -> int:
    """The Model.root code of ``"free"``, ``"pinned"`` or ``"rail"``; ValueError otherwise."""
    if not isinstance(root, str) or root not in ROOTS:
        raise ValueError(f"root must be one of {ROOTS}, got {root!r}")
    return ROOTS.index(root)


class Model(NamedTuple):
    """A SAR system as the kernel sees it (Sections II-III).

    Attributes:
        parents: (n,) int64, the tree: edge j = (parents[j+1], j+1), parents[0] = -1.
        order: (n,) int64, a root-to-leaf order of the nodes.
        m, inv_m: (n,) the masses m_i (M = diagM(m)) and 1/m_i (M^-1).
        lengths: (n-1,) the rod lengths ℓ_j.
        g: gravity, along -e_d.
        dim: d.
        L_e: (n-1, n-1) the node-weighted edge Laplacian D^T M^-1 D of Theorem 1 for trees of
            at most DENSE_MAX_EDGES rods with a free root; (0, 0) otherwise, where the kernel
            never forms it.
        root: ROOT_FREE, ROOT_PINNED or ROOT_RAIL (:data:`ROOTS`).
    """

    parents: NDArray[np.int64]
    order: NDArray[np.int64]
    m: Array
    inv_m: Array
    lengths: Array
    g: float
    dim: int
    L_e: Array
    root: int = ROOT_FREE

    # Copies and unpickled records stay read-only, as the kernel reads them: nothing writes a
    # model's arrays by accident (batch.py's _set_row unlocks them on purpose).
    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return _frozen, tuple(self)


def _frozen(*fields: object) -> Model:
    for f in fields:
        if isinstance(f, np.ndarray):
            f.flags.writeable = False
    return Model(*fields)  # type: ignore[arg-type]


def make_model(tree: Tree, masses: Array, lengths: Array, gravity: float, dim: int,
               root: str = "free") -> Model:
    """The record of a validated system (see :class:`sar_gym.SARSystem`, which calls this)."""
    code = root_code(root)
    m = np.array(masses, dtype=np.float64)
    inv_m = 1.0 / m
    dense = tree.n_edges <= DENSE_MAX_EDGES and code == ROOT_FREE
    L_e = tree.edge_laplacian(inv_m) if dense else np.zeros((0, 0))  # Def. 5 with W_n = M^-1
    return _frozen(np.ascontiguousarray(tree.parents, dtype=np.int64),
                   np.ascontiguousarray(tree.order, dtype=np.int64), m, inv_m,
                   np.array(lengths, dtype=np.float64),
                   float(gravity), int(dim), np.ascontiguousarray(L_e), code)


class EdgeInputs(NamedTuple):
    """The edge inputs U of Section IV, per rod j (edge_inputs_one in integrate.hpp applies them):

    | mode | u_j |
    |---|---|
    | LAW | P_j(−k_c e_c,j − k_v e_v,j + r̈_ej,d), eq. (proposed_future_control) |
    | TANGENTIAL | w_j0 n̂_j, n̂_j = r_ej turned +90° over ℓ_j (planar); in space |
    | | w_j0 P_j b_j + w_j1 (r_ej/ℓ_j) × b_j on the rod's frame vector b_j = ``frame[j]`` |
    | PROJECTED | P_j w_j |
    | PASSIVE | no force at all: F = 0 (gravity uncompensated) |
    | JOINT_TORQUE | no u_j: w_j is the torque τ_j of the motor at rod j's tail (N m; a scalar |
    | | in the plane, w_j0 P_j b_j + w_j1 (r_ej/ℓ_j) × b_j in space), applied as force couples |
    | | (``joint_forces_one`` in integrate.hpp); F = e_1 f_lᵀ + the couples, gravity uncompensated |

    In LAW, TANGENTIAL and PROJECTED, u_j ⊥ r_ej exactly (Proposition 1) and F follows the force
    structure of eq. (proposed_controller).

    Attributes:
        mode: LAW, TANGENTIAL, PROJECTED, PASSIVE or JOINT_TORQUE.
        w: (n-1, k) the agent's inputs (k = d - 1 tangential and joint-torque, d projected),
            m/s² (N m for joint torques).
        kc, kv: (n-1,) the gains k_c, k_v (LAW).
        Rd, Rd_dot, Rd_ddot: (S, n-1, d) Q_e,d and its derivatives at the RK4 stage samples
            (LAW; see _native/integrate.hpp:integrate_one).
        frame: (n-1, d) each rod's frame vector b_j, held over the call (TANGENTIAL in space;
            see sar_gym.envs.step.hpp:transport_frame).

    A batch of systems uses the same record with a leading axis on every array.
    """

    mode: int
    w: Array
    kc: Array
    kv: Array
    Rd: Array
    Rd_dot: Array
    Rd_ddot: Array
    frame: Array


def edge_inputs(mode: int, n_edges: int, dim: int, *, w: Array | None = None,
                kc: Array | float = 0.0, kv: Array | float = 0.0, Rd: Array | None = None,
                Rd_dot: Array | None = None, Rd_ddot: Array | None = None,
                frame: Array | None = None, batch: tuple[int, ...] = ()) -> EdgeInputs:
    """An :class:`EdgeInputs` with every unused array present (as zeros) and contiguous, so that
    every mode compiles to one type."""
    k = dim if mode == PROJECTED else (dim - 1 if mode in (TANGENTIAL, JOINT_TORQUE) else 1)
    zeros_t = np.zeros((*batch, 1, n_edges, dim))

    def arr(x, shape):
        out = np.zeros(shape) if x is None else np.asarray(x, dtype=np.float64)
        return np.ascontiguousarray(np.broadcast_to(out, shape) if out.ndim < len(shape) else out)

    Rd = zeros_t if Rd is None else np.ascontiguousarray(Rd, dtype=np.float64)
    return EdgeInputs(int(mode), arr(w, (*batch, n_edges, k)), arr(kc, (*batch, n_edges)),
                      arr(kv, (*batch, n_edges)), Rd,
                      zeros_t if Rd_dot is None else np.ascontiguousarray(Rd_dot, np.float64),
                      zeros_t if Rd_ddot is None else np.ascontiguousarray(Rd_ddot, np.float64),
                      arr(frame, (*batch, n_edges, dim)))


class Trace(NamedTuple):
    """Where the kernel (integrate_one in integrate.hpp) records the run: every ``record_every``
    steps and at the end, row r of each array. Q, Qdot, F: (R, n, d); lam: (R, n-1)."""

    Q: Array
    Qdot: Array
    F: Array
    lam: Array


class Exogenous(NamedTuple):
    """What acts on a system from outside its followers' law, at the RK4 stage samples (see
    _native/integrate.hpp:integrate_one; S = 2 n_steps + 1):

    Attributes:
        f_l: (S, d) the leader's force f_l(t), applied at node 0.
        f_ff: (S, d) the leader force the followers are *told*: the f̄_1 that the force structure
            of eq. (proposed_controller) feeds forward as m_i f̄_1 / m_1. ``f_l`` itself when
            the feed-forward is exact (the paper's assumption); zero or a delayed copy when not,
            and then the rods feel the difference.
        push: (n, d) external forces on the nodes, N, held over the call (zeros: none).

    A batch uses the same record with a leading axis on every array.
    """

    f_l: Array
    f_ff: Array
    push: Array


def exogenous(f_l: Array, n_nodes: int, f_ff: Array | None = None,
              push: Array | None = None) -> Exogenous:
    """An :class:`Exogenous` record for f_l (…, S, d): the feed-forward exact unless ``f_ff`` is
    given, and no push unless ``push`` (…, n, d) is."""
    f_l = np.ascontiguousarray(f_l, dtype=np.float64)
    batch, d = f_l.shape[:-2], f_l.shape[-1]
    return Exogenous(f_l, f_l if f_ff is None else np.ascontiguousarray(f_ff, np.float64),
                     np.zeros((*batch, n_nodes, d)) if push is None
                     else np.ascontiguousarray(push, np.float64))
