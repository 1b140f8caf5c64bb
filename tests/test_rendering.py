"""The pygame renderer of the SAR environments (sar_gym/envs/rendering.py).

Every test but the "human" ones draws off-screen ("rgb_array" never opens a display); the "human"
ones use SDL's dummy video driver, so the suite runs headless.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pygame")

from sar_gym.envs.rendering import LEADER_RING, SARRenderer

PARENTS = np.array([-1, 0, 0, 0, 3, 3])  # the paper's five-link tree, Fig. 3b
LENGTHS = np.full(5, 0.3)
SIZE = (600, 600)


def hang(Qe: np.ndarray, root: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Node positions from the root position and the edge vectors (parents come first)."""
    Q = np.zeros((PARENTS.size, 2))
    Q[0] = root
    for i in range(1, PARENTS.size):
        Q[i] = Q[PARENTS[i]] + Qe[i - 1]
    return Q


QE = np.array([[0.0, -0.3], [0.0, -0.3], [0.0, 0.3], [0.0, 0.3], [0.0, 0.3]])
Q0 = hang(QE)
F0 = np.tile([0.0, 9.81], (PARENTS.size, 1)) + np.array([[0.5, 0.0]] * PARENTS.size)


def make(**kwargs: object) -> SARRenderer:
    return SARRenderer(PARENTS, LENGTHS, kwargs.pop("render_mode", "rgb_array"), 50, **kwargs)


def red_mask(frame: np.ndarray, color: tuple[int, int, int] = LEADER_RING) -> np.ndarray:
    return np.all(np.abs(frame.astype(int) - np.array(color)) <= 12, axis=-1)


@pytest.fixture
def renderer():
    r = make()
    yield r
    r.close()


def test_rgb_array_frame_shape_dtype_and_not_blank(renderer: SARRenderer) -> None:
    frame = renderer.render(Q0, QE, F0, np.array([1.0, 0.0]), t=0.0)
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (SIZE[1], SIZE[0], 3)
    assert frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10
    # Far more than the grid is drawn: the rods are dark.
    assert (frame.sum(axis=-1) < 200).sum() > 500


def test_non_square_screen_size() -> None:
    r = make(screen_size=(320, 240))
    try:
        frame = r.render(Q0, QE, t=0.5)
        assert frame is not None and frame.shape == (240, 320, 3)
    finally:
        r.close()


def test_leader_ring_is_at_screen_centre_when_following(renderer: SARRenderer) -> None:
    # A leader far from the origin is still drawn at the centre.
    frame = renderer.render(hang(QE, root=(5.0, -3.0)), QE)
    assert frame is not None
    h, w = frame.shape[:2]
    red = red_mask(frame)
    near = red[h // 2 - 30 : h // 2 + 30, w // 2 - 30 : w // 2 + 30]
    assert near.sum() > 20
    assert near.sum() == red.sum()  # red appears nowhere else (no leader force given)


def test_view_on_origin_without_following() -> None:
    r = make(follow_leader=False)
    try:
        root = np.array([0.3, 0.2])
        frame = r.render(hang(QE, root=tuple(root)), QE)
        assert frame is not None
        h, w = frame.shape[:2]
        ys, xs = np.nonzero(red_mask(frame))
        cx = w / 2 + root[0] * r.scale
        cy = h / 2 - root[1] * r.scale  # y up
        assert abs(xs.mean() - cx) < 3 and abs(ys.mean() - cy) < 3
    finally:
        r.close()


def test_moving_the_robot_changes_the_frame(renderer: SARRenderer) -> None:
    a = renderer.render(Q0, QE)
    Qe = QE.copy()
    Qe[3] = 0.3 * np.array([np.sin(0.8), np.cos(0.8)])
    b = renderer.render(hang(Qe), QE)
    assert a is not None and b is not None
    assert np.any(a != b)


def test_translation_moves_the_grid_when_following(renderer: SARRenderer) -> None:
    a = renderer.render(Q0, QE)
    b = renderer.render(hang(QE, root=(0.037, 0.021)), QE)
    assert a is not None and b is not None
    assert np.any(a != b)  # same shape, same centre: only the world grid moved


def test_force_arrows_change_the_frame(renderer: SARRenderer) -> None:
    plain = renderer.render(Q0, QE, t=1.0)
    arrows = renderer.render(Q0, QE, F0, np.array([3.0, 2.0]), t=1.0)
    hidden = renderer.render(Q0, QE, F0, np.array([3.0, 2.0]), t=1.0, draw_forces=False)
    assert plain is not None and arrows is not None
    assert (np.any(plain != arrows, axis=-1)).sum() > 200
    np.testing.assert_array_equal(plain, hidden)


def test_leader_force_arrow_is_red(renderer: SARRenderer) -> None:
    from sar_gym.envs.rendering import LEADER_FORCE

    frame = renderer.render(Q0, None, None, np.array([10.0, 0.0]))
    assert frame is not None
    h, w = frame.shape[:2]
    ys, xs = np.nonzero(red_mask(frame, LEADER_FORCE))
    assert xs.size > 30 and xs.mean() > w / 2 + 10 and abs(ys.mean() - h / 2) < 5


def test_force_scale_never_grows(renderer: SARRenderer) -> None:
    renderer.render(Q0, QE, 100.0 * F0)
    big = renderer.max_force_seen
    renderer.render(Q0, QE, F0)
    assert renderer.max_force_seen == big
    assert big == pytest.approx(np.hypot(*(100.0 * F0[0])))


def test_ghost_is_optional_and_drawn(renderer: SARRenderer) -> None:
    none = renderer.render(Q0, None)
    same = renderer.render(Q0, QE)
    Qd = QE.copy()
    Qd[0] = 0.3 * np.array([np.sin(1.0), -np.cos(1.0)])
    ghost = renderer.render(Q0, Qd)
    assert none is not None and same is not None and ghost is not None
    assert np.any(none != ghost)
    # The ghost of the desired edge 0 sits where no rod is. The view follows the leader: Q0[0]
    # is at the screen centre, y points down, renderer.scale pixels per metre.
    width, height = renderer.screen_size
    x = round(width / 2 + Qd[0, 0] * renderer.scale)
    y = round(height / 2 - Qd[0, 1] * renderer.scale)
    assert np.any(ghost[y, x] != none[y, x])


def test_time_label_changes_the_frame(renderer: SARRenderer) -> None:
    if renderer.render(Q0) is not None and renderer.font is None:
        pytest.skip("pygame.font unavailable")
    a = renderer.render(Q0, t=1.23)
    b = renderer.render(Q0, t=4.56)
    assert np.any(a != b)


def test_nonfinite_positions_do_not_crash(renderer: SARRenderer) -> None:
    Q = Q0.copy()
    Q[4] = np.nan
    Q[5] = 1e9
    frame = renderer.render(Q, QE, F0, np.array([np.inf, 0.0]), t=float("nan"))
    assert frame is not None and frame.shape == (SIZE[1], SIZE[0], 3)


def test_bad_inputs_are_rejected(renderer: SARRenderer) -> None:
    with pytest.raises(ValueError):
        renderer.render(Q0[:-1])
    with pytest.raises(ValueError):
        renderer.render(Q0, QE[:-1])
    with pytest.raises(ValueError):
        renderer.render(Q0, QE, F0[:, :1])
    with pytest.raises(ValueError):
        renderer.render(Q0, QE, F0, np.zeros(3))
    with pytest.raises(ValueError):
        SARRenderer(PARENTS, LENGTHS, "ansi", 50)
    with pytest.raises(ValueError):
        SARRenderer(PARENTS, LENGTHS[:-1], "rgb_array", 50)
    with pytest.raises(ValueError, match="cycle"):
        SARRenderer([-1, 2, 1], [0.3, 0.3], "rgb_array", 50)  # cycle 1 <-> 2


def test_takes_a_tree_and_a_bad_tree_raises_the_trees_error() -> None:
    """SARRenderer takes a Tree (or parents, which must form one: the Tree's ValueError)."""
    from sar_gym import Tree

    tree = Tree(PARENTS)
    r = SARRenderer(tree, LENGTHS, "rgb_array", 50)
    try:
        assert r.tree is tree
        np.testing.assert_array_equal(r.parents, PARENTS)
        from_tree = r.render(Q0, QE, F0)
    finally:
        r.close()
    r = make()
    try:
        np.testing.assert_array_equal(from_tree, r.render(Q0, QE, F0))
    finally:
        r.close()
    for bad in ([-1, 2, 1], [0, 0, 1], [-1, 5]):
        with pytest.raises(ValueError) as from_tree_error:
            Tree(bad)
        with pytest.raises(ValueError) as from_renderer_error:
            SARRenderer(bad, np.full(len(bad) - 1, 0.3), "rgb_array", 50)
        assert str(from_renderer_error.value) == str(from_tree_error.value)


def test_parents_need_not_be_sorted() -> None:
    # Node 1 hangs from node 2, which comes later in the numbering: BFS order, not index order.
    parents = [-1, 2, 0]
    Qe = np.array([[0.2, 0.0], [0.0, -0.3]])
    r = SARRenderer(parents, [0.2, 0.3], "rgb_array", 50)
    try:
        Q = np.array([[0.0, 0.0], [0.2, -0.3], [0.0, -0.3]])
        assert r.render(Q, Qe) is not None
    finally:
        r.close()


def test_default_world_extent_frames_the_deepest_path() -> None:
    r = make()
    assert r.world_extent == pytest.approx(1.2 * 0.6)  # two rods of 0.3 from root to leaf
    assert r.grid_spacing == pytest.approx(0.1)
    r.close()


def test_rgb_array_does_not_open_a_display(renderer: SARRenderer) -> None:
    import pygame

    was = pygame.display.get_init()
    renderer.render(Q0, QE, F0, t=0.0)
    if not was:
        assert not pygame.display.get_init()


def test_human_mode_headless(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    r = SARRenderer(PARENTS, LENGTHS, "human", 1000)
    try:
        for k in range(3):
            assert r.render(Q0, QE, F0, np.array([1.0, 0.0]), t=0.02 * k) is None
    finally:
        r.close()
        r.close()


def test_close_is_idempotent_and_render_after_close_restarts() -> None:
    r = make()
    r.close()  # before any frame
    assert r.render(Q0, QE) is not None
    r.close()
    r.close()
    assert r.render(Q0, QE) is not None
    r.close()
