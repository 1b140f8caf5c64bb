"""The underlying graph of a SAR system (paper, Sections II and V-B): concrete trees, the paper's
printed D and H, relabelling by ``Tree.from_edges`` and every rejected input.

General identities over random trees (H D = I, D^T 1 = 0, ...) live in tests/test_properties.py;
here the trees are small and written out by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from sar_gym import Tree

FIVE_LINK = [-1, 0, 0, 0, 3, 3]  # Fig. 3b, nodes v1..v6 numbered 0..5

# Section V-B, typed in literally: D(G) and its left inverse H(G) for the five-link system.
PAPER_D = np.array([
    [-1, -1, -1, 0, 0],
    [1, 0, 0, 0, 0],
    [0, 1, 0, 0, 0],
    [0, 0, 1, -1, -1],
    [0, 0, 0, 1, 0],
    [0, 0, 0, 0, 1],
], dtype=float)
PAPER_H = np.array([
    [0, 1, 0, 0, 0, 0],
    [0, 0, 1, 0, 0, 0],
    [0, 0, 0, 1, 1, 1],
    [0, 0, 0, 0, 1, 0],
    [0, 0, 0, 0, 0, 1],
], dtype=float)


# --------------------------------------------------------------------------------------------
# the paper's five-link tree
# --------------------------------------------------------------------------------------------
def test_five_link_incidence_matches_paper():
    """D of Tree([-1,0,0,0,3,3]) is the incidence matrix printed in Section V-B (Definition 2)."""
    D = Tree(FIVE_LINK).incidence
    assert D.shape == (6, 5)
    np.testing.assert_array_equal(D, PAPER_D)


def test_five_link_head_matrix_matches_paper():
    """H of Tree([-1,0,0,0,3,3]) is the left inverse printed in Section V-B (Lemma 4: H D = I)."""
    tree = Tree(FIVE_LINK)
    assert tree.head_matrix.shape == (5, 6)
    np.testing.assert_array_equal(tree.head_matrix, PAPER_H)
    np.testing.assert_array_equal(PAPER_H @ PAPER_D, np.eye(5))


def test_two_link_incidence():
    """Fig. 2b: edges (v1,v2), (v1,v3) give D = [[-1,-1],[1,0],[0,1]], H = [[0,1,0],[0,0,1]]."""
    tree = Tree([-1, 0, 0])
    np.testing.assert_array_equal(tree.incidence, [[-1, -1], [1, 0], [0, 1]])
    np.testing.assert_array_equal(tree.head_matrix, [[0, 1, 0], [0, 0, 1]])


def test_matrices_are_read_only():
    """D and H are cached constants: writing into them is refused instead of corrupting the tree."""
    tree = Tree(FIVE_LINK)
    with pytest.raises(ValueError, match="read-only"):
        tree.incidence[0, 0] = 5.0
    with pytest.raises(ValueError, match="read-only"):
        tree.head_matrix[0, 0] = 5.0


def test_five_link_structure():
    """Edge j is (parents[j+1], j+1) (Lemma 1: n-1 edges, one per non-root head); children, order
    and depth of the five-link tree of Fig. 3b."""
    tree = Tree(FIVE_LINK)
    assert tree.n_nodes == 6
    assert tree.n_edges == 5
    np.testing.assert_array_equal(tree.parents, FIVE_LINK)
    assert tree.parents.dtype == np.int64
    np.testing.assert_array_equal(tree.edges, [[0, 1], [0, 2], [0, 3], [3, 4], [3, 5]])
    assert [c.tolist() for c in tree.children] == [[1, 2, 3], [], [], [4, 5], [], []]
    np.testing.assert_array_equal(tree.order, [0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(tree.depth, [0, 1, 1, 1, 2, 2])
    assert tree.labels == list(range(6))


def test_parents_property_is_a_copy():
    """Mutating the returned parent array does not change the tree."""
    tree = Tree(FIVE_LINK)
    p = tree.parents
    p[4] = 1
    np.testing.assert_array_equal(tree.parents, FIVE_LINK)
    np.testing.assert_array_equal(tree.incidence, PAPER_D)


def test_order_puts_every_node_after_its_parent():
    """A parent array whose parents come *after* their children still gives a root-to-leaf order
    (0 -> 2 -> 3 -> 1 -> 4), the right depths and children, and a valid D."""
    tree = Tree([-1, 3, 0, 2, 1])
    order = tree.order.tolist()
    np.testing.assert_array_equal(order, [0, 2, 3, 1, 4])
    pos = {v: k for k, v in enumerate(order)}
    assert all(pos[int(t)] < pos[int(h)] for t, h in tree.edges)
    np.testing.assert_array_equal(tree.depth, [0, 3, 1, 2, 4])
    assert [c.tolist() for c in tree.children] == [[2], [4], [3], [1], []]
    np.testing.assert_array_equal(tree.edges, [[3, 1], [0, 2], [2, 3], [1, 4]])
    # Lemma 4 for a chain: every edge's head component is everything below it.
    np.testing.assert_array_equal(tree.head_matrix @ tree.incidence, np.eye(4))
    np.testing.assert_array_equal(tree.head_matrix[1], [0, 1, 1, 1, 1])  # edge (0, 2)


def test_chain_and_star_depth():
    """A serial chain has depth i at node i; a star has every leaf at depth 1."""
    chain = Tree([-1, 0, 1, 2, 3])
    np.testing.assert_array_equal(chain.depth, [0, 1, 2, 3, 4])
    star = Tree([-1, 0, 0, 0])
    np.testing.assert_array_equal(star.depth, [0, 1, 1, 1])
    np.testing.assert_array_equal(star.head_matrix, np.c_[np.zeros(3), np.eye(3)])


def test_equality_and_hash():
    """Trees with the same parent array are equal and hash alike; different ones are not equal."""
    assert Tree(FIVE_LINK) == Tree(np.array(FIVE_LINK))
    assert hash(Tree(FIVE_LINK)) == hash(Tree(list(FIVE_LINK)))
    assert Tree(FIVE_LINK) != Tree([-1, 0, 0, 0, 3, 4])
    assert repr(Tree([-1, 0, 0])) == "Tree([-1, 0, 0])"


# --------------------------------------------------------------------------------------------
# from_edges
# --------------------------------------------------------------------------------------------
def test_from_edges_paper_numbering():
    """The five-link edges in the paper's 1-based numbering (Fig. 3b) rebuild Tree([-1,0,0,0,3,3])
    and the paper's D; labels map node i back to v_{i+1}."""
    tree = Tree.from_edges([(1, 2), (1, 3), (1, 4), (4, 5), (4, 6)])
    assert tree == Tree(FIVE_LINK)
    assert tree.labels == [1, 2, 3, 4, 5, 6]
    np.testing.assert_array_equal(tree.incidence, PAPER_D)


def test_from_edges_string_labels_shuffled():
    """String labels with edges listed out of order: nodes are renumbered breadth-first (children
    in listed order), labels[i] names node i, and every input edge (tail, head) survives."""
    edges = [("v4", "v6"), ("v1", "v2"), ("v4", "v5"), ("v1", "v4"), ("v1", "v3")]
    tree = Tree.from_edges(edges)
    assert tree.labels == ["v1", "v2", "v4", "v3", "v6", "v5"]
    np.testing.assert_array_equal(tree.parents, [-1, 0, 0, 0, 2, 2])
    got = {(tree.labels[t], tree.labels[h]) for t, h in tree.edges}
    assert got == set(edges)
    # The direction of each edge is kept in D: +1 at the head's row, -1 at the tail's.
    index = {lab: i for i, lab in enumerate(tree.labels)}
    D = tree.incidence
    for tail, head in edges:
        j = index[head] - 1  # edge j has head j + 1
        assert D[index[head], j] == 1.0
        assert D[index[tail], j] == -1.0
        assert np.count_nonzero(D[:, j]) == 2


def test_from_edges_arbitrary_integer_labels():
    """Integer labels in any numbering (not 0-based, root not smallest, root not listed first)."""
    edges = [(3, 10), (7, 3), (7, 42)]
    tree = Tree.from_edges(edges)
    assert tree.labels == [7, 3, 42, 10]
    np.testing.assert_array_equal(tree.parents, [-1, 0, 0, 1])
    assert {(tree.labels[t], tree.labels[h]) for t, h in tree.edges} == set(edges)
    np.testing.assert_array_equal(tree.depth, [0, 1, 1, 2])


def test_from_edges_single_rod_and_mixed_labels():
    """One rod between two hashable labels of different types is a valid two-node tree."""
    tree = Tree.from_edges([(("hip", 0), "knee")])
    assert tree.n_nodes == 2
    assert tree.labels == [("hip", 0), "knee"]
    np.testing.assert_array_equal(tree.incidence, [[-1], [1]])


# --------------------------------------------------------------------------------------------
# Laplacians (Definitions 4 and 5)
# --------------------------------------------------------------------------------------------
def test_laplacian_definition_and_shape():
    """L_w = D W_e D^T (Definition 4), shape (n, n), with the paper's D; L_w 1 = 0 (Lemma 2)."""
    w = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    Lw = Tree(FIVE_LINK).laplacian(w)
    assert Lw.shape == (6, 6)
    np.testing.assert_allclose(Lw, PAPER_D @ np.diag(w) @ PAPER_D.T, rtol=0, atol=1e-15)
    # Written out: node 0 touches edges 1-3, node 3 touches edges 3-5.
    expected = np.array([
        [6, -1, -2, -3, 0, 0],
        [-1, 1, 0, 0, 0, 0],
        [-2, 0, 2, 0, 0, 0],
        [-3, 0, 0, 12, -4, -5],
        [0, 0, 0, -4, 4, 0],
        [0, 0, 0, -5, 0, 5],
    ], dtype=float)
    np.testing.assert_array_equal(Lw, expected)
    np.testing.assert_array_equal(Lw @ np.ones(6), np.zeros(6))


def test_edge_laplacian_definition_and_shape():
    """L_e = D^T W_n D (Definition 5), shape (n-1, n-1); with W_n = M^-1 it is Theorem 1's L_e."""
    m = np.array([0.7, 0.2, 0.2, 0.5, 0.1, 0.1])  # Section V-B masses
    Le = Tree(FIVE_LINK).edge_laplacian(1.0 / m)
    assert Le.shape == (5, 5)
    np.testing.assert_allclose(Le, PAPER_D.T @ np.diag(1.0 / m) @ PAPER_D, rtol=1e-15, atol=0)
    # Diagonal: 1/m_tail + 1/m_head; edges sharing the tail v1 couple by +1/m_1, edges 3 and 4
    # (head of one is the tail of the other) by -1/m_4.
    np.testing.assert_allclose(np.diag(Le), [1 / 0.7 + 5, 1 / 0.7 + 5, 1 / 0.7 + 2, 2 + 10, 2 + 10])
    np.testing.assert_allclose(Le[0, 1], 1 / 0.7)
    np.testing.assert_allclose(Le[2, 3], -2.0)
    np.testing.assert_allclose(Le[3, 4], 2.0)
    assert Le[0, 3] == 0.0
    assert np.linalg.eigvalsh(Le).min() > 0  # positive definite, as in the proof of Theorem 1


@pytest.mark.parametrize("weights", [np.ones(4), np.ones(6), np.ones((5, 1)), 1.0])
def test_laplacian_rejects_wrong_weight_shape(weights):
    """L_w needs one weight per edge; other shapes raise a ValueError naming the expected shape."""
    with pytest.raises(ValueError, match=r"edge weights must have shape \(5,\)"):
        Tree(FIVE_LINK).laplacian(weights)


@pytest.mark.parametrize("weights", [np.ones(5), np.ones(7), np.ones((6, 6))])
def test_edge_laplacian_rejects_wrong_weight_shape(weights):
    """L_e needs one weight per node; other shapes raise a ValueError naming the expected shape."""
    with pytest.raises(ValueError, match=r"node weights must have shape \(6,\)"):
        Tree(FIVE_LINK).edge_laplacian(weights)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_laplacians_reject_non_finite_weights(bad):
    """NaN or inf weights are refused by both Laplacians."""
    tree = Tree(FIVE_LINK)
    with pytest.raises(ValueError, match="edge weights must be finite"):
        tree.laplacian([1.0, bad, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="node weights must be finite"):
        tree.edge_laplacian([1.0, 1.0, 1.0, bad, 1.0, 1.0])


# --------------------------------------------------------------------------------------------
# rejected parent arrays
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("parents", [[], [-1], np.array([], dtype=np.int64)])
def test_fewer_than_two_nodes(parents):
    """A SAR system needs at least one rod (Lemma 1: n-1 >= 1 edges)."""
    with pytest.raises(ValueError, match="at least 2 nodes"):
        Tree(parents)


@pytest.mark.parametrize("parents", [[0, 0], [1, -1], [2, 0, 0]])
def test_root_must_have_parent_minus_one(parents):
    """parents[0] must be -1: node 0 is the root (the leader)."""
    with pytest.raises(ValueError, match=r"root and must have parent -1, got parents\[0\]"):
        Tree(parents)


@pytest.mark.parametrize("parents", [[-1, -1], [-1, 0, -1], [-1, 0, 1, -1]])
def test_second_root(parents):
    """Only node 0 may have parent -1 (an arborescence has one root, Definition 1)."""
    with pytest.raises(ValueError, match="second root"):
        Tree(parents)


@pytest.mark.parametrize(("parents", "where"), [
    ([-1, 5], r"parents\[1\]=5"),
    ([-1, 0, 3], r"parents\[2\]=3"),
    ([-1, 0, -2], r"parents\[2\]=-2"),
])
def test_parent_out_of_range(parents, where):
    """A parent index outside [0, n-1] is rejected, and the message points at the entry."""
    with pytest.raises(ValueError, match=f"parent out of range: {where}"):
        Tree(parents)


@pytest.mark.parametrize(("parents", "lost"), [
    ([-1, 2, 1], r"\[1, 2\]"),          # 1 <-> 2
    ([-1, 0, 3, 4, 2], r"\[2, 3, 4\]"),  # 2 -> 4 -> 3 -> 2
    ([-1, 0, 2], r"\[2\]"),             # node 2 is its own parent
])
def test_cycle_in_parent_array(parents, lost):
    """A cycle of parents is not an arborescence (Definition 1); the message names the cycle's
    nodes, which the root cannot reach."""
    with pytest.raises(ValueError, match=f"cycle: nodes {lost}.*unreachable"):
        Tree(parents)


def test_cycle_below_a_valid_branch_is_unreachable():
    """A valid branch 0 -> 1 plus a detached cycle 2 <-> 3: the cycle's nodes are reported as
    unreachable from the root."""
    with pytest.raises(ValueError, match=r"nodes \[2, 3\].*root cannot reach them"):
        Tree([-1, 0, 3, 2])


@pytest.mark.parametrize("parents", [[-1.0, 0.0], np.array([-1.0, 0.0, 0.0]), ["-1", "0"]])
def test_non_integer_parents(parents):
    """Parent indices must be integers; floats and strings are refused."""
    with pytest.raises(ValueError, match="sequence of integers"):
        Tree(parents)


@pytest.mark.parametrize("parents", [[[-1, 0]], np.array([[-1, 0], [0, 0]]), np.int64(-1)])
def test_parents_must_be_one_dimensional(parents):
    """A 2-D (or 0-D) parent array is refused, the message giving the shape it got."""
    with pytest.raises(ValueError, match=r"1-D sequence of integers, got shape"):
        Tree(parents)


# --------------------------------------------------------------------------------------------
# rejected edge lists
# --------------------------------------------------------------------------------------------
def test_from_edges_empty():
    """An empty edge list has no rod."""
    with pytest.raises(ValueError, match=r"at least 2 nodes.*no edges"):
        Tree.from_edges([])


@pytest.mark.parametrize("edges", [
    [("a", "b"), ("b", "a")],
    [(0, 1), (1, 2), (2, 0)],
])
def test_from_edges_pure_cycle(edges):
    """A directed cycle through every node leaves no root (Definition 1 forbids closed loops)."""
    with pytest.raises(ValueError, match="cycle: every node has a parent, so there is no root"):
        Tree.from_edges(edges)


@pytest.mark.parametrize("edges", [
    [("r", "a"), ("x", "y"), ("y", "x")],
    [("r", "a"), ("a", "b"), ("x", "y"), ("y", "z"), ("z", "x")],
])
def test_from_edges_unreachable_cycle(edges):
    """A cycle hanging off no edge from the root: its nodes are unreachable and named."""
    with pytest.raises(ValueError, match=r"unreachable nodes \['x', 'y'.*the root 'r'"):
        Tree.from_edges(edges)


@pytest.mark.parametrize(("edges", "node"), [
    ([("a", "b"), ("c", "b")], "b"),                                # a merge
    ([("r", "a"), ("r", "b"), ("a", "c"), ("b", "c")], "c"),        # a diamond (undirected loop)
])
def test_from_edges_two_parents(edges, node):
    """A node that is the head of two edges breaks Lemma 1 (each non-root node heads one edge)."""
    with pytest.raises(ValueError, match=f"node '{node}' is the head of two edges.*at most one"):
        Tree.from_edges(edges)


def test_from_edges_self_loop():
    """A rod from a node to itself is a self-loop, a (length-one) cycle."""
    with pytest.raises(ValueError, match=r"self-loop"):
        Tree.from_edges([("r", "a"), ("a", "a")])


def test_from_edges_second_root():
    """Two disconnected rods have two roots."""
    with pytest.raises(ValueError, match=r"second root: nodes \['a', 'c'\]"):
        Tree.from_edges([("a", "b"), ("c", "d")])


@pytest.mark.parametrize("edges", [[("a", "b", "c")], [("a",)]])
def test_from_edges_not_pairs(edges):
    """Every edge must be a (tail, head) pair."""
    with pytest.raises(ValueError, match=r"\(tail, head\) pair"):
        Tree.from_edges(edges)
