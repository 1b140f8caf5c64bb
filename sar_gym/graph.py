"""The underlying graph of a SAR system (paper, Section II and Section III).

A SAR system's rods form an *arborescence* (Definition 1): a directed tree rooted at the leader,
node 0. Each non-root node ``i`` is the head of exactly one edge (Lemma 1), so edges are numbered by
their heads: edge ``j`` is ``(parents[j + 1], j + 1)``. With that numbering the incidence matrix D
(Definition 2) and its left inverse H (Lemma 4) of ``Tree([-1, 0, 0, 0, 3, 3])`` are exactly the
matrices printed in the paper's Section V-B.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Tree"]


class Tree:
    """An arborescence rooted at node 0, given by each node's parent.

    Args:
        parents: ``parents[i]`` is the tail of the edge whose head is node ``i``; ``parents[0]``
            must be ``-1`` (node 0 is the root, the leader). Edge ``j`` is
            ``(parents[j + 1], j + 1)``.

    Raises:
        ValueError: if ``parents`` does not describe an arborescence rooted at 0: fewer than 2
            nodes, a parent out of range, a second root, a cycle, or a node the root cannot reach.
    """

    def __init__(self, parents: Sequence[int] | NDArray[np.integer]) -> None:
        p = np.asarray(parents)
        if p.ndim != 1:
            raise ValueError(f"parents must be a 1-D sequence of integers, got shape {p.shape}")
        if not (np.issubdtype(p.dtype, np.integer) or p.size == 0):
            raise ValueError(f"parents must be a sequence of integers, got dtype {p.dtype}")
        n = p.size
        if n < 2:
            raise ValueError(
                f"a SAR system needs at least 2 nodes (one rod), got {n}; "
                "parents must be like [-1, 0, ...]"
            )
        p = p.astype(np.int64)
        if p[0] != -1:
            raise ValueError(f"node 0 is the root and must have parent -1, got parents[0]={p[0]}")
        roots = np.flatnonzero(p == -1)
        if roots.size > 1:
            raise ValueError(
                f"second root: nodes {roots.tolist()} all have parent -1; an arborescence has "
                "exactly one root (node 0)"
            )
        bad = np.flatnonzero((p[1:] < 0) | (p[1:] >= n)) + 1
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"parent out of range: parents[{i}]={p[i]}, expected an index in [0, {n - 1}]"
            )
        self._parents = p
        self._order = self._root_to_leaf_order()
        self.labels: list[Hashable] = list(range(n))  # original labels (see from_edges)

    @classmethod
    def from_edges(cls, edges: Sequence[tuple[Hashable, Hashable]]) -> Tree:
        """Build a tree from ``(tail, head)`` pairs with nodes labelled in any way.

        The root is the one node that is never a head. Nodes are renumbered root-to-leaf in
        breadth-first order (children in the order their edges are listed); ``tree.labels[i]`` is
        the original label of node ``i``.

        Raises:
            ValueError: on an empty list, a node with two parents (a cycle or a merge), no root or
                a second root, or nodes the root cannot reach.
        """
        edges = [tuple(e) for e in edges]
        if not edges:
            raise ValueError("a SAR system needs at least 2 nodes (one rod), got no edges")
        if any(len(e) != 2 for e in edges):
            raise ValueError("each edge must be a (tail, head) pair")
        labels: list[Hashable] = []
        for e in edges:
            for v in e:
                if v not in labels:
                    labels.append(v)
        parent_of: dict[Hashable, Hashable] = {}
        children: dict[Hashable, list[Hashable]] = {v: [] for v in labels}
        for tail, head in edges:
            if tail == head:
                raise ValueError(f"cycle: edge ({tail!r}, {head!r}) is a self-loop")
            if head in parent_of:
                raise ValueError(
                    f"node {head!r} is the head of two edges (from {parent_of[head]!r} and "
                    f"{tail!r}); in an arborescence each node has at most one parent"
                )
            parent_of[head] = tail
            children[tail].append(head)
        roots = [v for v in labels if v not in parent_of]
        if not roots:
            raise ValueError("cycle: every node has a parent, so there is no root")
        if len(roots) > 1:
            raise ValueError(
                f"second root: nodes {roots!r} have no parent; an arborescence has exactly one root"
            )
        order = [roots[0]]
        for v in order:  # breadth-first: the list grows while we walk it
            order.extend(children[v])
        if len(order) < len(labels):
            lost = [v for v in labels if v not in set(order)]
            raise ValueError(
                f"unreachable nodes {lost!r}: the root {roots[0]!r} has no directed path to them "
                "(they lie on a cycle)"
            )
        index = {v: i for i, v in enumerate(order)}
        tree = cls([-1] + [index[parent_of[v]] for v in order[1:]])
        tree.labels = order
        return tree

    def _root_to_leaf_order(self) -> NDArray[np.int64]:
        """Breadth-first order from the root; every node appears after its parent."""
        n = self.n_nodes
        kids: list[list[int]] = [[] for _ in range(n)]
        for i in range(1, n):
            kids[int(self._parents[i])].append(i)
        order = [0]
        for v in order:
            order.extend(kids[v])
        if len(order) < n:
            lost = sorted(set(range(n)) - set(order))
            raise ValueError(
                f"cycle: nodes {lost} never reach the root by following parents, so the root "
                "cannot reach them (unreachable nodes)"
            )
        return np.asarray(order, dtype=np.int64)

    # -- structure ----------------------------------------------------------------------------
    @property
    def parents(self) -> NDArray[np.int64]:
        """``parents[i]``, the tail of the edge with head ``i`` (``-1`` for the root)."""
        return self._parents.copy()

    @property
    def n_nodes(self) -> int:
        """n, the number of point masses."""
        return int(self._parents.size)

    @property
    def n_edges(self) -> int:
        """n - 1, the number of rods (Lemma 1)."""
        return self.n_nodes - 1

    @cached_property
    def edges(self) -> NDArray[np.int64]:
        """Edge list, shape (n-1, 2): row j is (tail, head) = (parents[j+1], j+1)."""
        heads = np.arange(1, self.n_nodes, dtype=np.int64)
        return np.stack([self._parents[1:], heads], axis=1)

    @property
    def order(self) -> NDArray[np.int64]:
        """A root-to-leaf (topological) order of the nodes, starting at the root 0."""
        return self._order.copy()

    @cached_property
    def children(self) -> list[NDArray[np.int64]]:
        """``children[i]``: the heads of the edges whose tail is node ``i``."""
        return [np.flatnonzero(self._parents == i).astype(np.int64) for i in range(self.n_nodes)]

    @cached_property
    def depth(self) -> NDArray[np.int64]:
        """Number of edges on the path from the root to each node."""
        d = np.zeros(self.n_nodes, dtype=np.int64)
        for i in self._order[1:]:
            d[i] = d[self._parents[i]] + 1
        return d

    # -- traversals ---------------------------------------------------------------------------
    def edge_coordinates(self, Q: ArrayLike) -> NDArray[np.float64]:
        """Q_e = D^T Q, eq. (Qe), for Q of shape (..., n, d): row j is r_ej = q_head - q_tail.

        Maps velocities Q̇ to Q̇_e too. The inverse is :meth:`nodes_from_edges`.
        """
        Q = np.asarray(Q, dtype=float)
        if Q.ndim < 2 or Q.shape[-2] != self.n_nodes:
            raise ValueError(f"Q must have shape (..., {self.n_nodes}, d), got {Q.shape}")
        return Q[..., 1:, :] - Q[..., self._parents[1:], :]

    def nodes_from_edges(self, Qe: ArrayLike, root: ArrayLike | None = None) -> NDArray[np.float64]:
        """Q from Q_e and the root's position (zero by default): the inverse of D^T, walked from
        the root along :attr:`order`. Qe of shape (..., n-1, d); root (..., d)."""
        Qe = np.asarray(Qe, dtype=float)
        if Qe.ndim < 2 or Qe.shape[-2] != self.n_edges:
            raise ValueError(f"Q_e must have shape (..., {self.n_edges}, d), got {Qe.shape}")
        Q = np.zeros((*Qe.shape[:-2], self.n_nodes, Qe.shape[-1]))
        if root is not None:
            Q[..., 0, :] = root
        for i in self._order[1:]:
            Q[..., i, :] = Q[..., self._parents[i], :] + Qe[..., i - 1, :]
        return Q

    # -- matrices -----------------------------------------------------------------------------
    @cached_property
    def incidence(self) -> NDArray[np.float64]:
        """D, shape (n, n-1), Definition 2: d_ij = +1 at the head of e_j, -1 at its tail."""
        n = self.n_nodes
        D = np.zeros((n, n - 1))
        j = np.arange(n - 1)
        D[j + 1, j] = 1.0
        D[self._parents[1:], j] = -1.0
        D.flags.writeable = False
        return D

    @cached_property
    def head_matrix(self) -> NDArray[np.float64]:
        """H, shape (n-1, n), Lemma 4: h_ji = 1 iff node i is in the head component of G \\ e_j.

        The head component of edge j is the subtree rooted at its head, j + 1. H D = I.
        """
        n = self.n_nodes
        H = np.zeros((n - 1, n))
        H[np.arange(n - 1), np.arange(1, n)] = 1.0  # each head is in its own component
        for i in self._order[:0:-1]:  # leaves first: fold each subtree into its parent edge's row
            k = self._parents[i]
            if k:
                H[k - 1] += H[i - 1]
        H.flags.writeable = False
        return H

    def laplacian(self, weights: ArrayLike) -> NDArray[np.float64]:
        """Edge-weighted graph Laplacian L_w = D W_e D^T, shape (n, n) (Definition 4).

        With ``weights = lambda`` this is the L_w of Theorem 1, and Gamma = L_w Q.
        """
        w = _vector(weights, self.n_edges, "edge weights")
        D = self.incidence
        return (D * w) @ D.T

    def edge_laplacian(self, node_weights: ArrayLike) -> NDArray[np.float64]:
        """Node-weighted edge Laplacian L_e = D^T W_n D, shape (n-1, n-1) (Definition 5).

        With ``node_weights = 1 / masses`` this is the L_e of Theorem 1 and Corollary 1.
        """
        w = _vector(node_weights, self.n_nodes, "node weights")
        D = self.incidence
        return D.T @ (D * w[:, None])

    def __repr__(self) -> str:
        return f"Tree({self._parents.tolist()})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Tree) and np.array_equal(self._parents, other._parents)

    def __hash__(self) -> int:
        return hash(self._parents.tobytes())


def _vector(x: ArrayLike, size: int, what: str) -> NDArray[np.float64]:
    v = np.asarray(x, dtype=float)
    if v.shape != (size,):
        raise ValueError(f"{what} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite, got {v}")
    return v
