"""Pygame renderer for the SAR Gymnasium environments, in the style of Gymnasium's classic control.

A :class:`SARRenderer` draws one planar tree of point masses joined by rigid rods:

* a faint metric grid fixed to the world (it scrolls when the view follows the leader, so motion
  stays visible), with the world axes a shade darker;
* the desired shape "ghosted" in light grey behind the robot, hung from the actual root position;
* the rods as thick dark lines, the followers as blue discs and the leader (node 0, the root) as a
  larger white disc with a red ring;
* optional force arrows, F[i] at node i (orange) and the exogenous leader force at node 0 (red);
* a time label ``t = 1.23 s``.

``"rgb_array"`` draws on an off-screen :class:`pygame.Surface` only and never opens a display, so it
runs headless without ``SDL_VIDEODRIVER``; ``"human"`` opens a window and paces itself with
``pygame.time.Clock.tick(fps)``. pygame is imported lazily, so the rest of sar_gym works without it.

It takes a :class:`~sar_gym.graph.Tree`, whose traversals it uses; the y axis points up.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled
from numpy.typing import ArrayLike, NDArray

from sar_gym.graph import Tree

__all__ = ["SARRenderer"]

RENDER_MODES = ("human", "rgb_array")

# Colours (RGB), a light palette close to classic control's white background.
BACKGROUND = (255, 255, 255)
GRID = (236, 236, 236)
AXES = (205, 205, 205)
GHOST = (196, 196, 196)
ROD = (45, 45, 45)
FOLLOWER = (31, 119, 180)
FOLLOWER_EDGE = (20, 78, 120)
LEADER_FILL = (255, 255, 255)
LEADER_RING = (214, 39, 40)
FORCE = (255, 127, 14)
LEADER_FORCE = (200, 20, 30)
TEXT = (70, 70, 70)

_PIXEL_LIMIT = 30_000.0  # gfxdraw takes 16-bit coordinates; clip far-off points to this


def _import_pygame() -> Any:
    """Import pygame (and check gfxdraw), raising gymnasium's DependencyNotInstalled if missing."""
    try:
        import pygame
        from pygame import gfxdraw  # noqa: F401  (pygame.gfxdraw must be importable)
    except ImportError as e:
        raise DependencyNotInstalled(
            'pygame is not installed, run `pip install "sar-gym[render]"` '
            '(or `pip install "gymnasium[classic-control]"`)'
        ) from e
    return pygame


def _nice_step(target: float) -> float:
    """Largest 1, 2 or 5 times a power of ten that does not exceed ``target``."""
    if not np.isfinite(target) or target <= 0:
        return 0.1
    exponent = np.floor(np.log10(target))
    base = 10.0**exponent
    for mult in (5.0, 2.0, 1.0):
        if mult * base <= target * (1 + 1e-9):
            return float(mult * base)
    return float(base)


class SARRenderer:
    """Draws a planar SAR system (a tree of point masses joined by rods) with pygame.

    Args:
        tree: the robot's :class:`~sar_gym.graph.Tree` (or its ``parents``, which must form one):
            node 0 is the root, the leader; edge ``j`` joins ``parents[j + 1]`` to ``j + 1``.
        lengths: ``(n - 1,)`` rod lengths in metres, used to size the default view.
        render_mode: ``"human"`` (a window, :meth:`render` returns ``None``) or ``"rgb_array"``
            (an off-screen surface, :meth:`render` returns the frame).
        fps: frame rate the ``"human"`` window is paced at (``clock.tick(fps)``); ``0`` means
            unpaced. Unused by ``"rgb_array"``.
        screen_size: ``(width, height)`` of the frame in pixels.
        world_extent: half-width in metres of the visible world along the shorter screen side
            (the view is ``2 * world_extent`` wide). Default ``1.2 * L``, L the sum of the rod
            lengths along the deepest root-to-leaf path: any shape hung from a centred root fits
            with a 20 % margin (Gymnasium's Acrobot frames its reach the same way).
        follow_leader: centre the view on the root (the leader) at every frame; otherwise on the
            world origin.
        force_scale: metres of arrow per newton. Default (``None``): automatic,
            ``world_extent / (4 * max(1, largest |force| seen so far))``, so the longest arrow is
            at most a quarter of the half-width and the scale never grows between frames.
        grid_spacing: grid pitch in metres. Default: the largest 1-2-5 step not above a twelfth
            of the view width (0.1 m for the five-link system).

    Raises:
        ValueError: on an unknown render mode, a malformed tree, mismatched ``lengths`` or a
            non-positive size.
    """

    def __init__(
        self,
        tree: Tree | ArrayLike,
        lengths: ArrayLike,
        render_mode: str,
        fps: float,
        screen_size: tuple[int, int] = (600, 600),
        world_extent: float | None = None,
        follow_leader: bool = True,
        force_scale: float | None = None,
        grid_spacing: float | None = None,
    ) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
        self.tree: Tree = tree if isinstance(tree, Tree) else Tree(tree)  # validates
        self.parents: NDArray[np.int64] = self.tree.parents
        self.n_nodes: int = self.tree.n_nodes
        self.order: NDArray[np.int64] = self.tree.order
        ell = np.asarray(lengths, dtype=np.float64)
        if ell.shape != (self.n_nodes - 1,):
            raise ValueError(f"lengths must have shape ({self.n_nodes - 1},), got {ell.shape}")
        if not np.all(np.isfinite(ell)) or np.any(ell <= 0):
            raise ValueError(f"lengths must be finite and positive, got {ell}")
        self.lengths: NDArray[np.float64] = ell
        width, height = (int(s) for s in screen_size)
        if width <= 0 or height <= 0:
            raise ValueError(f"screen_size must be positive, got {screen_size}")
        self.screen_size: tuple[int, int] = (width, height)
        if not np.isfinite(fps) or fps < 0:
            raise ValueError(f"fps must be finite and >= 0, got {fps}")
        self.render_mode: str = render_mode
        self.fps: float = float(fps)

        depth = np.zeros(self.n_nodes)
        for i in self.order[1:]:
            depth[i] = depth[self.parents[i]] + ell[i - 1]
        self.reach: float = float(depth.max())  # longest root-to-leaf path, metres
        if world_extent is None:
            world_extent = 1.2 * self.reach
        if not np.isfinite(world_extent) or world_extent <= 0:
            raise ValueError(f"world_extent must be finite and positive, got {world_extent}")
        self.world_extent: float = float(world_extent)
        self.follow_leader: bool = bool(follow_leader)
        if force_scale is not None and (not np.isfinite(force_scale) or force_scale <= 0):
            raise ValueError(f"force_scale must be finite and positive, got {force_scale}")
        self.force_scale: float | None = None if force_scale is None else float(force_scale)
        if grid_spacing is None:
            grid_spacing = _nice_step(2.0 * self.world_extent / 12.0)
        if not np.isfinite(grid_spacing) or grid_spacing <= 0:
            raise ValueError(f"grid_spacing must be finite and positive, got {grid_spacing}")
        self.grid_spacing: float = float(grid_spacing)
        self.max_force_seen: float = 0.0

        # Pixels per metre and the sizes of what is drawn, in pixels.
        self.scale: float = min(width, height) / (2.0 * self.world_extent)
        unit = min(width, height) / 600.0
        shortest_px = float(ell.min()) * self.scale
        self._node_r: int = max(3, round(min(11.0 * unit, 0.3 * shortest_px)))
        self._leader_r: int = max(self._node_r + 2, round(1.4 * self._node_r))
        self._ring_w: int = max(2, round(0.3 * self._leader_r))
        self._rod_w: float = max(2.0, min(7.0 * unit, 0.6 * self._node_r))
        self._ghost_w: float = max(1.5, 0.45 * self._rod_w)
        self._ghost_r: int = max(2, round(0.6 * self._node_r))
        self._arrow_w: float = max(2.0, 3.0 * unit)
        self._font_px: int = max(15, round(22 * unit))

        self._pygame: Any = None
        self.screen: Any = None  # the window ("human") or the off-screen surface ("rgb_array")
        self.clock: Any = None
        self.font: Any = None
        self._font_failed: bool = False
        self.closed: bool = False

    # ------------------------------------------------------------------ set-up and tear-down

    def _ensure_ready(self) -> Any:
        """Import pygame and create the screen, clock and font on first use."""
        pygame = self._pygame
        if pygame is None:
            pygame = self._pygame = _import_pygame()
        if self.screen is None:
            if self.render_mode == "human":
                pygame.display.init()
                self.screen = pygame.display.set_mode(self.screen_size)
                pygame.display.set_caption("sar_gym")
            else:  # "rgb_array": an off-screen surface, no display needed
                self.screen = pygame.Surface(self.screen_size)
            self.closed = False
        if self.clock is None:
            self.clock = pygame.time.Clock()
        if self.font is None and not self._font_failed:
            try:
                if not pygame.font.get_init():
                    pygame.font.init()
                self.font = pygame.font.Font(None, self._font_px)
            except Exception:  # no SDL_ttf or no default font: draw without text
                self.font = None
                self._font_failed = True
        return pygame

    def close(self) -> None:
        """Close the window (``"human"``) and drop the surfaces; safe to call any number of times.

        Only the display subsystem is shut down (and only by a ``"human"`` renderer), not all of
        pygame, so other renderers in the same process keep working. A later :meth:`render`
        starts afresh.
        """
        if self._pygame is not None and self.render_mode == "human" and self.screen is not None:
            try:
                self._pygame.display.quit()
            except Exception:  # pragma: no cover - pygame already torn down
                pass
        self.screen = None
        self.clock = None
        self.font = None
        self.closed = True

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ geometry helpers

    def _center(self, Q: NDArray[np.float64]) -> NDArray[np.float64]:
        """World point shown at the screen centre: the root when following, else the origin."""
        if self.follow_leader and np.all(np.isfinite(Q[0])):
            return Q[0].copy()
        return np.zeros(2)

    def _to_screen(
        self, points: NDArray[np.float64], center: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """World points ``(..., 2)`` to pixel coordinates (x right, y down), clipped to 16 bits."""
        width, height = self.screen_size
        xy = np.empty_like(points, dtype=np.float64)
        xy[..., 0] = width / 2.0 + (points[..., 0] - center[0]) * self.scale
        xy[..., 1] = height / 2.0 - (points[..., 1] - center[1]) * self.scale
        return np.clip(xy, -_PIXEL_LIMIT, _PIXEL_LIMIT)

    # ------------------------------------------------------------------ drawing primitives

    @staticmethod
    def _thick_line(
        gfx: Any,
        surf: Any,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        width: float,
        color: tuple[int, int, int],
        caps: bool = True,
    ) -> None:
        """Anti-aliased line of ``width`` pixels from ``a`` to ``b`` (a filled quad, round caps)."""
        seg = b - a
        length = float(np.hypot(seg[0], seg[1]))
        half = width / 2.0
        if length < 1e-9:
            if caps:
                SARRenderer._disc(gfx, surf, a, half, color)
            return
        nrm = np.array([-seg[1], seg[0]]) * (half / length)
        quad = [tuple(a + nrm), tuple(b + nrm), tuple(b - nrm), tuple(a - nrm)]
        gfx.aapolygon(surf, quad, color)
        gfx.filled_polygon(surf, quad, color)
        if caps and width >= 3:
            SARRenderer._disc(gfx, surf, a, half, color)
            SARRenderer._disc(gfx, surf, b, half, color)

    @staticmethod
    def _disc(
        gfx: Any, surf: Any, c: NDArray[np.float64], r: float, color: tuple[int, int, int]
    ) -> None:
        """Anti-aliased filled circle of radius ``r`` pixels."""
        x, y, ri = round(float(c[0])), round(float(c[1])), max(1, round(r))
        gfx.aacircle(surf, x, y, ri, color)
        gfx.filled_circle(surf, x, y, ri, color)

    def _arrow(
        self,
        gfx: Any,
        surf: Any,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        color: tuple[int, int, int],
    ) -> None:
        """Arrow from pixel ``a`` to pixel ``b``: a shaft and a filled triangular head."""
        seg = b - a
        length = float(np.hypot(seg[0], seg[1]))
        if length < 2.0:
            return
        along = seg / length
        head_len = min(4.0 * self._arrow_w, 0.45 * length)
        head_half = 0.55 * head_len
        base = b - along * head_len
        self._thick_line(gfx, surf, a, base + along * 0.5, self._arrow_w, color, caps=False)
        nrm = np.array([-along[1], along[0]])
        tri = [tuple(b), tuple(base + nrm * head_half), tuple(base - nrm * head_half)]
        gfx.aapolygon(surf, tri, color)
        gfx.filled_polygon(surf, tri, color)

    def _draw_grid(self, pygame: Any, surf: Any, center: NDArray[np.float64]) -> None:
        """Faint grid fixed to the world (lines at multiples of ``grid_spacing``) and the axes."""
        width, height = self.screen_size
        half_w, half_h = width / (2.0 * self.scale), height / (2.0 * self.scale)
        step = self.grid_spacing
        # Never draw more than a few hundred lines, whatever the spacing.
        while (2 * half_w / step) + (2 * half_h / step) > 400:
            step *= 2.0
        for axis, (lo, hi) in enumerate(
            ((center[0] - half_w, center[0] + half_w), (center[1] - half_h, center[1] + half_h))
        ):
            k0, k1 = int(np.ceil(lo / step)), int(np.floor(hi / step))
            for k in range(k0, k1 + 1):
                pos = k * step
                color = AXES if k == 0 else GRID
                if axis == 0:
                    x = round(width / 2.0 + (pos - center[0]) * self.scale)
                    pygame.draw.line(surf, color, (x, 0), (x, height - 1))
                else:
                    y = round(height / 2.0 - (pos - center[1]) * self.scale)
                    pygame.draw.line(surf, color, (0, y), (width - 1, y))

    # ------------------------------------------------------------------ the frame

    def _check(self, name: str, X: ArrayLike | None, shape: tuple[int, ...]) -> NDArray | None:
        if X is None:
            return None
        A = np.asarray(X, dtype=np.float64)
        if A.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {A.shape}")
        return A

    def render(
        self,
        Q: ArrayLike,
        Qe_desired: ArrayLike | None = None,
        F: ArrayLike | None = None,
        leader_force: ArrayLike | None = None,
        t: float | None = None,
        draw_forces: bool = True,
    ) -> NDArray[np.uint8] | None:
        """Draw one frame.

        Args:
            Q: ``(n, 2)`` node positions in metres (node 0 the root, the leader).
            Qe_desired: ``(n - 1, 2)`` desired edge vectors Q_e,d (``Rd`` inside), drawn as a
                grey ghost hung from the actual root; ``None`` draws no ghost.
            F: ``(n, 2)`` forces at the nodes, drawn as orange arrows; ``None`` draws none.
            leader_force: ``(2,)`` exogenous force f_l on the leader, a red arrow at node 0.
            t: simulation time for the label ``t = 1.23 s``; ``None`` draws no label.
            draw_forces: draw the force arrows (when given).

        Returns:
            ``"rgb_array"``: the frame, ``(height, width, 3)`` uint8. ``"human"``: ``None``.

        Raises:
            ValueError: if an array has the wrong shape.
        """
        n = self.n_nodes
        Qa = self._check("Q", Q, (n, 2))
        assert Qa is not None
        Rd = self._check("Qe_desired", Qe_desired, (n - 1, 2))
        Fa = self._check("F", F, (n, 2))
        f_l = self._check("leader_force", leader_force, (2,))

        pygame = self._ensure_ready()
        gfx = pygame.gfxdraw
        surf = self.screen
        surf.fill(BACKGROUND)
        center = self._center(Qa)
        self._draw_grid(pygame, surf, center)
        finite = np.all(np.isfinite(Qa), axis=1)
        S = self._to_screen(np.nan_to_num(Qa), center)

        # The desired shape, ghosted, behind everything else.
        if Rd is not None and finite[0]:
            Q_ghost = self.tree.nodes_from_edges(Rd, root=Qa[0])
            ok = np.all(np.isfinite(Q_ghost), axis=1)
            ghost_px = self._to_screen(np.nan_to_num(Q_ghost), center)
            for i in self.order[1:]:
                k = self.parents[i]
                if ok[i] and ok[k]:
                    self._thick_line(gfx, surf, ghost_px[k], ghost_px[i], self._ghost_w, GHOST)
            for i in self.order[1:]:
                if ok[i]:
                    x, y = round(ghost_px[i, 0]), round(ghost_px[i, 1])
                    gfx.aacircle(surf, x, y, self._ghost_r, GHOST)
                    gfx.filled_circle(surf, x, y, self._ghost_r, GHOST)

        # Rods.
        for i in self.order[1:]:
            k = self.parents[i]
            if finite[i] and finite[k]:
                self._thick_line(gfx, surf, S[k], S[i], self._rod_w, ROD)

        # Force arrows, under the masses so that they leave the discs' rims.
        if draw_forces and (Fa is not None or f_l is not None):
            mags = []
            if Fa is not None:
                mags.append(np.hypot(Fa[:, 0], Fa[:, 1]))
            if f_l is not None:
                mags.append(np.atleast_1d(np.hypot(f_l[0], f_l[1])))
            mag = np.concatenate(mags)  # |force| of every arrow
            mag = mag[np.isfinite(mag)]
            if mag.size:
                self.max_force_seen = max(self.max_force_seen, float(mag.max()))
            scale = self.force_scale
            if scale is None:
                scale = self.world_extent / (4.0 * max(1.0, self.max_force_seen))
            if Fa is not None:
                for i in range(n):
                    if finite[i] and np.all(np.isfinite(Fa[i])):
                        tip = self._to_screen(Qa[i] + scale * Fa[i], center)
                        self._arrow(gfx, surf, S[i], tip, FORCE)
            if f_l is not None and finite[0] and np.all(np.isfinite(f_l)):
                tip = self._to_screen(Qa[0] + scale * f_l, center)
                self._arrow(gfx, surf, S[0], tip, LEADER_FORCE)

        # Masses: followers, then the leader on top.
        for i in range(1, n):
            if finite[i]:
                self._disc(gfx, surf, S[i], self._node_r, FOLLOWER_EDGE)
                self._disc(gfx, surf, S[i], self._node_r - 1.5, FOLLOWER)
        if finite[0]:
            self._disc(gfx, surf, S[0], self._leader_r, LEADER_RING)
            self._disc(gfx, surf, S[0], self._leader_r - self._ring_w, LEADER_FILL)

        # Time label.
        if t is not None and self.font is not None and np.isfinite(t):
            try:
                label = self.font.render(f"t = {float(t):.2f} s", True, TEXT, BACKGROUND)
                surf.blit(label, (10, 8))
            except Exception:  # font subsystem gone (e.g. pygame.quit elsewhere): skip text
                self.font = None

        if self.render_mode == "human":
            pygame.event.pump()
            if self.fps > 0:
                self.clock.tick(self.fps)
            pygame.display.flip()
            return None
        frame = pygame.surfarray.array3d(surf)  # (W, H, 3)
        return np.ascontiguousarray(np.transpose(frame, (1, 0, 2)), dtype=np.uint8)
