"""The 3D (perspective) view of the pygame renderer (sar_gym/envs/rendering.py).

Everything draws off-screen ("rgb_array" never opens a display) except the "human" test, which
uses SDL's dummy video driver, so the suite runs headless. Positions are built in the camera's
frame (right, up, towards the camera) around the leader, which the view follows, so that the
tests say where things must land on screen.
"""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pygame")

from sar_gym.envs.rendering import (
    GHOST,
    LEADER_FILL,
    LEADER_FORCE,
    LEADER_RING,
    ROD,
    SARRenderer,
)

REPO = Path(__file__).resolve().parents[1]
# The renderer before the 3D view (2D only); the 2D frames must stay pixel-identical to its.
REFERENCE_COMMIT = "8af5dfd03a37e5a015c94ed64f1a04a457f8ccc3"

PARENTS = np.array([-1, 0, 0, 0, 3, 3])  # the five-link tree: two rods down, one up, two more
LENGTHS = np.full(5, 0.3)
SIZE = (600, 600)


def make(parents=PARENTS, lengths=LENGTHS, **kwargs: object) -> SARRenderer:
    return SARRenderer(parents, lengths, kwargs.pop("render_mode", "rgb_array"), 50, **kwargs)


def world(r: SARRenderer, xyz, root=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Camera-frame offsets (right, up, towards the camera) from ``root`` to world points."""
    return np.asarray(root, float) + np.asarray(xyz, float) @ r.camera_basis


def hang(Qe: np.ndarray, root, parents=PARENTS) -> np.ndarray:
    Q = np.zeros((len(parents), 3))
    Q[0] = root
    for i in range(1, len(parents)):
        Q[i] = Q[parents[i]] + Qe[i - 1]
    return Q


def five_link(r: SARRenderer, root=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A five-rod tree with rod 1 pointing at the camera and rod 2 away from it."""
    Qe = 0.3 * np.array([[0, 0, 1], [0, 0, -1], [0, 1, 0], [-0.6, 0.8, 0], [0.6, 0.8, 0]])
    Qe = Qe @ r.camera_basis
    return hang(Qe, root), Qe


def color_mask(frame: np.ndarray, color, tol: int = 12) -> np.ndarray:
    return np.all(np.abs(frame.astype(int) - np.array(color)) <= tol, axis=-1)


def blue_mask(frame: np.ndarray) -> np.ndarray:
    """The followers' pixels (fill, rim, highlight): blue well above red; nothing else is."""
    f = frame.astype(int)
    return f[..., 2] - f[..., 0] > 40


@pytest.fixture
def renderer():
    r = make()
    yield r
    r.close()


def test_camera_defaults_and_projection(renderer: SARRenderer) -> None:
    r = renderer
    assert (r.camera_azimuth, r.camera_elevation) == (-60.0, 20.0)
    assert r.camera_distance == pytest.approx(3.0 * r.world_extent)
    np.testing.assert_allclose(r.camera_basis @ r.camera_basis.T, np.eye(3), atol=1e-12)
    right, up, back = r.camera_basis
    assert right[2] == 0 and up[2] > 0  # level horizon, z up on screen
    assert back[1] < 0 and back[0] > 0 and back[2] > 0  # in front (-y), right, above
    # At the target's depth the 3D view has the 2D view's scale.
    assert r.focal_length == pytest.approx(r.scale * r.camera_distance)
    px, depth = r.project(world(r, [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.5]]))
    np.testing.assert_allclose(px[0], (SIZE[0] / 2, SIZE[1] / 2))
    np.testing.assert_allclose(px[1] - px[0], (0.1 * r.scale, 0), atol=1e-9)
    np.testing.assert_allclose(px[2] - px[0], (0, -0.1 * r.scale), atol=1e-9)
    np.testing.assert_allclose(depth, r.camera_distance - np.array([0, 0, 0, 0.5]))
    np.testing.assert_allclose(px[3], px[0])  # along the line of sight: the same pixel


def test_frame_shape_dtype_and_not_blank(renderer: SARRenderer) -> None:
    Q, Qe = five_link(renderer)
    F = np.tile([0.0, 0.0, 9.81], (6, 1))
    frame = renderer.render(Q, Qe, F, np.array([1.0, 0.0, 0.0]), t=0.0)
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (SIZE[1], SIZE[0], 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10
    assert (frame.sum(axis=-1) < 200).sum() > 500  # dark rods
    assert blue_mask(frame).sum() > 500  # followers
    small = make(screen_size=(320, 240))
    try:
        assert small.render(Q, Qe, t=0.5).shape == (240, 320, 3)
    finally:
        small.close()


def test_leader_at_centre_when_following_and_origin_otherwise() -> None:
    r = make()
    try:
        Q, Qe = five_link(r, root=(4.0, -3.0, 2.0))
        frame = r.render(Q, Qe)
        ys, xs = np.nonzero(color_mask(frame, LEADER_RING))
        assert xs.size > 20
        # The ring shows round the edges of node 1's disc, which hides its centre.
        assert abs(np.median(xs) - SIZE[0] / 2) < 3 and abs(np.median(ys) - SIZE[1] / 2) < 3
    finally:
        r.close()
    r = make([-1, 0], [0.3], follow_leader=False)
    try:
        root = world(r, [0.2, 0.1, 0.0])
        Q = np.array([root, root + world(r, [0.0, -0.3, 0.0])])
        frame = r.render(Q)
        ys, xs = np.nonzero(color_mask(frame, LEADER_RING))
        assert abs(xs.mean() - (SIZE[0] / 2 + 0.2 * r.scale)) < 3
        assert abs(ys.mean() - (SIZE[1] / 2 - 0.1 * r.scale)) < 3
    finally:
        r.close()


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_moving_a_node_in_x_y_and_z_changes_the_frame(renderer: SARRenderer, axis: int) -> None:
    Q, Qe = five_link(renderer)
    a = renderer.render(Q, Qe)
    Q2 = Q.copy()
    Q2[4, axis] += 0.05
    b = renderer.render(Q2, Qe)
    assert np.any(a != b, axis=-1).sum() > 50


def test_depth_scales_the_discs() -> None:
    """A mass moved along the line of sight stays at its pixel, larger when nearer."""
    r = make([-1, 0], [0.3])
    try:
        back = r.camera_basis[2]
        counts = []
        for toward in (-0.4, 0.0, 0.4):
            leaf = world(r, [0.35, 0.0, 0.0])
            cam = back * r.camera_distance
            leaf = leaf + toward * (cam - leaf) / np.linalg.norm(cam - leaf)  # along its ray
            Q = np.array([[0.0, 0.0, 0.0], leaf])
            frame = r.render(Q)
            px, _ = r.project(leaf, Q[0])
            np.testing.assert_allclose(px, r.project(world(r, [0.35, 0, 0]))[0], atol=1e-6)
            x, y = round(px[0]), round(px[1])
            counts.append(blue_mask(frame[y - 40 : y + 40, x - 40 : x + 40]).sum())
        assert counts[0] < counts[1] < counts[2]
        assert counts[2] > 1.3 * counts[0]
    finally:
        r.close()


def test_the_nearer_of_two_overlapping_discs_is_on_top() -> None:
    r = make([-1, 0], [0.3])
    try:
        h, w = SIZE[1], SIZE[0]
        in_front = np.array([[0.0, 0.0, 0.0], world(r, [0.0, 0.0, 0.3])])
        frame = r.render(in_front)
        assert blue_mask(frame[h // 2 - 2 : h // 2 + 3, w // 2 - 2 : w // 2 + 3]).all()
        behind = np.array([[0.0, 0.0, 0.0], world(r, [0.0, 0.0, -0.3])])
        frame = r.render(behind)
        centre = frame[h // 2 - 2 : h // 2 + 3, w // 2 - 2 : w // 2 + 3]
        assert color_mask(centre, LEADER_FILL, tol=2).all()
        assert blue_mask(frame).sum() == 0  # the smaller, farther follower is hidden
        assert color_mask(frame, LEADER_RING).sum() > 50
    finally:
        r.close()


def test_nearer_rods_occlude_farther_ones() -> None:
    """Rod 1-2 (horizontal on screen) crosses rod 3-4 (vertical) and passes over the follower 5;
    whichever is nearer the camera is drawn over the other."""
    parents = [-1, 0, 1, 0, 3, 0]
    r = make(parents, np.full(5, 0.3))
    try:
        root = np.zeros(3)
        cam = root + r.camera_distance * r.camera_basis[2]
        screen_xy = np.array([[0.0, 0.0], [-0.25, 0.3], [0.25, 0.3], [0.0, 0.1], [0.0, 0.5],
                              [0.15, 0.3]])  # where each node is drawn, in metres at the target
        at_target = world(r, np.c_[screen_xy, np.zeros(6)])

        def frame_with(s_horizontal: float, s_vertical: float, s_ball: float) -> np.ndarray:
            s = np.array([0.0, s_horizontal, s_horizontal, s_vertical, s_vertical, s_ball])
            return r.render(cam + (at_target - cam) * (1.0 - s[:, None]))  # along their rays

        def pixel(xy) -> tuple[int, int]:
            px, _ = r.project(world(r, [*xy, 0.0]), root)
            return round(px[1]), round(px[0])

        cross, ball = pixel((0.0, 0.3)), pixel((0.15, 0.3))
        near_h = frame_with(0.1, -0.1, -0.1)  # the horizontal rod in front
        near_v = frame_with(-0.1, 0.1, 0.1)  # the vertical rod and the ball in front
        assert (near_h[ball].astype(int) < 100).all()  # the rod hides the ball's centre
        assert blue_mask(near_h[ball[0] - 12 : ball[0] + 13, ball[1] - 12 : ball[1] + 13]).any()
        assert blue_mask(near_v[ball[0] - 1 : ball[0] + 2, ball[1] - 1 : ball[1] + 2]).all()
        # Where the rods cross, the nearer one's shade shows: the farther is faded by depth.
        assert np.abs(near_h[cross].astype(int) - np.array(ROD)).max() <= 3
        assert np.abs(near_v[cross].astype(int) - np.array(ROD)).max() <= 3
        far_v = near_h[pixel((0.0, 0.42))].astype(int)  # the far vertical rod, off the crossing
        far_h = near_v[pixel((-0.1, 0.3))].astype(int)  # the far horizontal rod
        assert far_v.min() > ROD[0] + 6 and far_h.min() > ROD[0] + 6
    finally:
        r.close()


def test_ghost_is_optional_and_drawn(renderer: SARRenderer) -> None:
    Q, Qe = five_link(renderer)
    none = renderer.render(Q, None)
    Qd = Qe.copy()
    Qd[2] = world(renderer, [0.3, 0.0, 0.0])  # the up rod, desired level to the right
    ghost = renderer.render(Q, Qd)
    assert np.any(none != ghost)
    px, _ = renderer.project(Q[0] + Qd[2], Q[0])
    x, y = round(px[0]), round(px[1])
    assert color_mask(ghost[y - 2 : y + 3, x - 2 : x + 3], GHOST, tol=6).all()
    assert not color_mask(none[y - 2 : y + 3, x - 2 : x + 3], GHOST, tol=6).any()


def test_force_arrows_draw_and_can_be_hidden(renderer: SARRenderer) -> None:
    Q, Qe = five_link(renderer)
    F = np.tile([0.5, 0.0, 9.81], (6, 1))
    f_l = world(renderer, [3.0, 0.0, 0.0])  # to the right on screen
    plain = renderer.render(Q, Qe, t=1.0)
    arrows = renderer.render(Q, Qe, F, f_l, t=1.0)
    hidden = renderer.render(Q, Qe, F, f_l, t=1.0, draw_forces=False)
    assert np.any(plain != arrows, axis=-1).sum() > 200
    np.testing.assert_array_equal(plain, hidden)
    # The leader's force: a red arrow to the right of the centre (node 1 hides the leader).
    r2 = make()
    try:
        frame = r2.render(Q, None, None, f_l)
        ys, xs = np.nonzero(color_mask(frame, LEADER_FORCE))
        assert xs.size > 30 and xs.mean() > SIZE[0] / 2 + 10 and abs(ys.mean() - SIZE[1] / 2) < 5
    finally:
        r2.close()
    # Auto force scale: never grows, norms in 3D.
    renderer.render(Q, Qe, 100.0 * F)
    big = renderer.max_force_seen
    renderer.render(Q, Qe, F)
    assert renderer.max_force_seen == big == pytest.approx(100.0 * np.linalg.norm(F[0]))


def test_grid_scrolls_with_the_world(renderer: SARRenderer) -> None:
    """The same shape moved in x, y or z: the robot is drawn alike, the ground grid is not."""
    Q, Qe = five_link(renderer)
    a = renderer.render(Q, Qe)
    for shift in ([0.037, 0, 0], [0, 0.041, 0], [0, 0, 0.13]):
        b = renderer.render(Q + np.array(shift), Qe)
        assert np.any(a != b, axis=-1).sum() > 50, shift
    flat = make(shadows=False, ground_z=None)  # the grid through the leader, no shadows
    try:
        # Far from the world's origin (behind the camera, so its little axes are not drawn),
        # a grid through the leader does not show vertical motion, only horizontal motion.
        away = -30.0 * np.r_[flat.camera_basis[2, :2], 0.0] / np.hypot(*flat.camera_basis[2, :2])
        a = flat.render(Q + away, Qe)
        b = flat.render(Q + away + np.array([0, 0, 0.13]), Qe)
        np.testing.assert_array_equal(a, b)
        c = flat.render(Q + away + np.array([0.037, 0, 0]), Qe)
        assert np.any(a != c)
    finally:
        flat.close()


def test_grid_stays_in_view_far_above_and_below_the_ground() -> None:
    r = make()
    try:
        bare = make(parents=[-1, 0], lengths=[0.3])
        for z in (2.6, 10.0, -1.0, -30.0):
            Q = np.array([[0.0, 0.0, z], [0.0, 0.0, z - 0.3]])
            frame = bare.render(Q)
            grey = np.all(frame < 250, axis=-1) & ~np.any(frame < 120, axis=-1)
            assert grey.sum() > 2000, z  # the grid (not only the robot) is there
        bare.close()
    finally:
        r.close()


def test_shadows_are_drawn_under_what_is_above_the_ground() -> None:
    with_s, without = make(), make(shadows=False)
    try:
        Q, Qe = five_link(with_s, root=(0.0, 0.0, 1.0))
        assert np.any(with_s.render(Q, Qe) != without.render(Q, Qe))
        Q, Qe = five_link(with_s, root=(0.0, 0.0, -0.6))  # all below the ground: no shadows
        assert Q[:, 2].max() < 0
        np.testing.assert_array_equal(with_s.render(Q, Qe), without.render(Q, Qe))
    finally:
        with_s.close()
        without.close()


def test_time_label_changes_the_frame(renderer: SARRenderer) -> None:
    Q, _ = five_link(renderer)
    if renderer.render(Q) is not None and renderer.font is None:
        pytest.skip("pygame.font unavailable")
    assert np.any(renderer.render(Q, t=1.23) != renderer.render(Q, t=4.56))


def test_nonfinite_positions_do_not_crash_as_in_2d(renderer: SARRenderer) -> None:
    """As the 2D view: non-finite (or huge) positions are left out, not an error; what raises
    ValueError is a wrong shape."""
    Q, Qe = five_link(renderer)
    Q[4] = np.nan
    Q[5] = 1e9
    F = np.tile([0.0, 0.0, 9.81], (6, 1))
    frame = renderer.render(Q, Qe, F, np.array([np.inf, 0.0, 0.0]), t=float("nan"))
    assert frame is not None and frame.shape == (SIZE[1], SIZE[0], 3)
    Q2 = Q.copy()
    Q2[0] = np.inf  # the leader: the view falls back to the origin
    assert renderer.render(Q2, Qe, F).shape == (SIZE[1], SIZE[0], 3)
    near = five_link(renderer)[0]
    near[1] = world(renderer, [0.0, 0.0, renderer.camera_distance + 1.0])  # behind the camera
    assert renderer.render(near, Qe, F).shape == (SIZE[1], SIZE[0], 3)


def test_bad_inputs_are_rejected(renderer: SARRenderer) -> None:
    Q, Qe = five_link(renderer)
    for args in (
        (Q[:-1],),
        (Q[:, :1],),
        (np.zeros((6, 4)),),
        (Q, Qe[:, :2]),  # mixed dimensions
        (Q, Qe, np.zeros((6, 2))),
        (Q, Qe, None, np.zeros(2)),
    ):
        with pytest.raises(ValueError):
            renderer.render(*args)
    two_d = make(dim=2)
    with pytest.raises(ValueError):
        two_d.render(Q)
    two_d.close()
    three_d = make(dim=3)
    with pytest.raises(ValueError):
        three_d.render(Q[:, :2])
    assert three_d.render(Q) is not None
    three_d.close()
    for kwargs in ({"dim": 4}, {"camera_elevation": 91.0}, {"camera_distance": 0.0},
                   {"camera_azimuth": np.nan}, {"ground_z": np.inf}):
        with pytest.raises(ValueError):
            make(**kwargs)


def test_one_renderer_draws_both_dimensions(renderer: SARRenderer) -> None:
    Q, Qe = five_link(renderer)
    assert renderer.render(Q, Qe).shape == (SIZE[1], SIZE[0], 3)
    Q2 = np.array([[0, 0], [0, -0.3], [0, -0.3], [0, 0.3], [0, 0.6], [0, 0.6]], float)
    assert renderer.render(Q2).shape == (SIZE[1], SIZE[0], 3)


def _reference_renderer():
    """SARRenderer as of REFERENCE_COMMIT, imported from the file's text in git."""
    try:
        src = subprocess.run(
            ["git", "show", f"{REFERENCE_COMMIT}:sar_gym/envs/rendering.py"],
            cwd=REPO, capture_output=True, text=True, check=True, timeout=30,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("git or the reference commit is unavailable")
    path = Path(__import__("tempfile").mkdtemp()) / "rendering_reference.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("rendering_reference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SARRenderer


def test_2d_frames_are_unchanged() -> None:
    Old = _reference_renderer()
    QE = np.array([[0.0, -0.3], [0.0, -0.3], [0.0, 0.3], [0.0, 0.3], [0.0, 0.3]])
    Qd = QE.copy()
    Qd[0] = 0.3 * np.array([np.sin(1.0), -np.cos(1.0)])
    F = np.tile([0.5, 9.81], (6, 1))
    for kwargs in ({}, {"screen_size": (320, 240)}, {"follow_leader": False},
                   {"force_scale": 0.01, "grid_spacing": 0.07}):
        new = SARRenderer(PARENTS, LENGTHS, "rgb_array", 50, **kwargs)
        old = Old(PARENTS, LENGTHS, "rgb_array", 50, **kwargs)
        try:
            for root in ((0.0, 0.0), (0.37, -0.21)):
                Q = _hang2(QE, root)
                for args in ((Q,), (Q, Qd, F, np.array([1.0, 0.5]), 1.23),
                             (Q, None, 30.0 * F, None, 0.5)):
                    np.testing.assert_array_equal(new.render(*args), old.render(*args))
            Qn = _hang2(QE, (0.0, 0.0))
            Qn[4], Qn[5] = np.nan, 1e9
            args = (Qn, QE, F, np.array([np.inf, 0.0]), float("nan"))
            np.testing.assert_array_equal(new.render(*args), old.render(*args))
        finally:
            new.close()
            old.close()


def _hang2(Qe: np.ndarray, root) -> np.ndarray:
    Q = np.zeros((PARENTS.size, 2))
    Q[0] = root
    for i in range(1, PARENTS.size):
        Q[i] = Q[PARENTS[i]] + Qe[i - 1]
    return Q


def test_human_mode_headless(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    r = make(render_mode="human")
    r.fps = 1000.0
    try:
        Q, Qe = five_link(r)
        for k in range(3):
            assert r.render(Q, Qe, np.tile([0.0, 0.0, 9.81], (6, 1)), t=0.02 * k) is None
    finally:
        r.close()
        r.close()


def _env_ids() -> list[str]:
    try:
        import gymnasium as gym

        import sar_gym  # noqa: F401  (registers the ids)
    except Exception:  # pragma: no cover
        return []
    return [i for i in ("sar_gym/FiveLink3D-v0", "sar_gym/RandomTree3D-v0") if i in gym.registry]


@pytest.mark.parametrize("env_id", ["sar_gym/FiveLink3D-v0", "sar_gym/RandomTree3D-v0"])
def test_3d_envs_render(env_id: str, tmp_path: Path) -> None:
    if env_id not in _env_ids():
        pytest.skip(f"{env_id} is not registered")
    import gymnasium as gym

    env = gym.make(env_id, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        for _ in range(5):
            env.step(env.action_space.sample())
        frame = env.render()
        assert isinstance(frame, np.ndarray)
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert blue_mask(frame).sum() > 100  # the followers are in view
        assert color_mask(frame, LEADER_RING).sum() > 20  # and so is the leader
        if env_id.startswith("sar_gym/FiveLink3D"):
            import pygame

            surf = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
            pygame.image.save(surf, str(tmp_path / "fivelink3d_frame.png"))
            try:
                pygame.image.save(surf, "/tmp/fivelink3d_frame.png")
            except (OSError, pygame.error):  # pragma: no cover - /tmp not writable
                pass
    finally:
        env.close()
