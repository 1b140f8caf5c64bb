"""Pygame renderer for the SAR Gymnasium environments, in the style of Gymnasium's classic control.

A :class:`SARRenderer` draws one tree of point masses joined by rigid rods, planar (``Q`` of shape
``(n, 2)``, y up) or spatial (``Q`` of shape ``(n, 3)``, z up, gravity along -z):

* a faint metric grid fixed to the world (it scrolls when the view follows the leader, so motion
  stays visible), with the world axes a shade darker;
* the desired shape "ghosted" in light grey behind the robot, hung from the actual root position;
* the rods as thick dark lines, the followers as blue discs and the leader (node 0, the root) as a
  larger white disc with a red ring;
* optional force arrows, F[i] at node i (orange) and the exogenous leader force at node 0 (red);
* a time label ``t = 1.23 s``.

In 3D the same picture is seen through a fixed perspective camera (by default from the front
right, azimuth -60 deg, 20 deg above the horizon; see :class:`SARRenderer`) aimed at the leader:
the grid lies on the horizontal plane z = ``ground_z`` (the world's z = 0 by default) and fades
with distance, short x, y and z axes mark the world origin, and the rods, masses and arrows are
drawn far to near (painter's algorithm) with their widths and radii scaled by depth, so nearer
parts occlude farther ones.

``"rgb_array"`` draws on an off-screen :class:`pygame.Surface` only and never opens a display, so it
runs headless without ``SDL_VIDEODRIVER``; ``"human"`` opens a window and paces itself with
``pygame.time.Clock.tick(fps)``. pygame is imported lazily, so the rest of sar_gym works without it.

It takes a :class:`~sar_gym.graph.Tree`, whose traversals it uses.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from gymnasium.error import DependencyNotInstalled
from numpy.typing import ArrayLike, NDArray

from sar_gym.graph import Tree

__all__ = ["Camera", "SARRenderer"]

RENDER_MODES = ("human", "rgb_array")

# Colours (RGB), a light palette close to classic control's white background.
BACKGROUND = (255, 255, 255)
GRID = (236, 236, 236)
AXES = (205, 205, 205)
GHOST = (196, 196, 196)
ROD = (45, 45, 45)
CONTACT = (214, 39, 40)  # a rod in contact (collisions on): red
FOLLOWER = (31, 119, 180)
FOLLOWER_EDGE = (20, 78, 120)
LEADER_FILL = (255, 255, 255)
LEADER_RING = (214, 39, 40)
FORCE = (255, 127, 14)
LEADER_FORCE = (200, 20, 30)
TEXT = (70, 70, 70)
# 3D only: the origin's short axes, the shadows and the followers' highlight.
AXES_3D = (150, 150, 150)
SHADOW = (222, 222, 222)
FOLLOWER_HIGHLIGHT = (140, 190, 225)

_PIXEL_LIMIT = 30_000.0  # gfxdraw takes 16-bit coordinates; clip far-off points to this

# 3D defaults (see SARRenderer): the camera and how the scene fades with depth.
CAMERA_AZIMUTH = -60.0  # degrees about +z from +x: the camera sits in front (-y) and to the right
CAMERA_ELEVATION = 20.0  # degrees above the horizontal plane
CAMERA_DISTANCE_FACTOR = 3.0  # camera-to-target distance, in world_extents (a ~37 deg view)
# The ground grid is drawn at full strength where its cells are at least GRID_FULL times their 2D
# size on screen and fades out to nothing at GRID_ZERO times (at most 4 pixels); where even the
# nearest visible cells would be fainter, the pitch doubles until they are not.
GRID_FULL = 0.75
GRID_ZERO = 0.35
_NEAR_FACTOR = 0.05  # near clipping plane, as a fraction of the camera distance
_FADE_MAX = 0.45  # the farthest parts of the robot are blended this much into the background


@dataclass(frozen=True)
class Camera:
    """The view a :class:`SARRenderer` draws: the frame, the part of the world it shows and, in
    3D, where the camera looks from. Every field has the renderer's default, so ``Camera()`` is
    the default view and ``Camera(azimuth=30.0)`` changes only that.

    Args:
        screen_size: ``(width, height)`` of the frame in pixels.
        world_extent: half-width in metres of the visible world along the shorter screen side
            (the view is ``2 * world_extent`` wide). ``None``: ``1.2 * L``, L the sum of the rod
            lengths along the deepest root-to-leaf path (set by the renderer, which knows L).
        follow_leader: centre the view on the root (the leader) at every frame; otherwise on the
            world origin.
        azimuth: 3D only: the camera's azimuth in degrees, about +z from +x (default -60: in
            front of the x-z plane, to the right).
        elevation: 3D only: the camera's elevation above the horizontal in degrees, in
            [-90, 90] (default 20).
        distance: 3D only: metres from the camera to the target; ``None``:
            ``3 * world_extent``.
        ground_z: 3D only: height of the horizontal plane the grid is drawn on, in world metres
            (default 0, the world's ground level, so that vertical motion moves the grid too);
            ``None`` puts it through the target, at the leader's level. Where the plane is out of
            view (the camera under it, looking down) the grid is drawn through the target.

    Raises:
        ValueError: on a non-positive screen size, world extent or distance, a non-finite
            azimuth or ground height, or an elevation outside [-90, 90].
    """

    screen_size: tuple[int, int] = (600, 600)
    world_extent: float | None = None
    follow_leader: bool = True
    azimuth: float = CAMERA_AZIMUTH
    elevation: float = CAMERA_ELEVATION
    distance: float | None = None
    ground_z: float | None = 0.0

    # The renderer's keyword arguments of old (before the record), by the field each sets.
    KEYWORDS: ClassVar[dict[str, str]] = {
        "screen_size": "screen_size", "world_extent": "world_extent",
        "follow_leader": "follow_leader", "camera_azimuth": "azimuth",
        "camera_elevation": "elevation", "camera_distance": "distance", "ground_z": "ground_z",
    }

    def __post_init__(self) -> None:
        try:
            width, height = (int(s) for s in self.screen_size)
        except (TypeError, ValueError) as e:
            raise ValueError(f"screen_size must be (width, height) in pixels, got "
                             f"{self.screen_size!r}") from e
        if width <= 0 or height <= 0:
            raise ValueError(f"screen_size must be positive, got {self.screen_size}")
        object.__setattr__(self, "screen_size", (width, height))
        if self.world_extent is not None and (not np.isfinite(self.world_extent)
                                              or self.world_extent <= 0):
            raise ValueError(
                f"world_extent must be finite and positive, got {self.world_extent}")
        az, el = float(self.azimuth), float(self.elevation)
        if not np.isfinite(az) or not np.isfinite(el) or abs(el) > 90.0:
            raise ValueError(
                f"camera_azimuth must be finite and camera_elevation in [-90, 90], got {az}, {el}"
            )
        object.__setattr__(self, "azimuth", az)
        object.__setattr__(self, "elevation", el)
        if self.distance is not None and (not np.isfinite(self.distance) or self.distance <= 0):
            raise ValueError(f"camera_distance must be finite and positive, got {self.distance}")
        if self.ground_z is not None and not np.isfinite(self.ground_z):
            raise ValueError(f"ground_z must be finite or None, got {self.ground_z}")
        object.__setattr__(self, "follow_leader", bool(self.follow_leader))

    @classmethod
    def from_keywords(cls, camera: Camera | None = None, **keywords: Any) -> Camera:
        """``camera`` (default :class:`Camera`) with the renderer's old keyword names
        (``screen_size``, ``world_extent``, ``follow_leader``, ``camera_azimuth``,
        ``camera_elevation``, ``camera_distance``, ``ground_z``) applied over it.

        Raises:
            TypeError: on a keyword that is none of these, or a ``camera`` that is not a
                :class:`Camera`.
        """
        if camera is None:
            camera = cls()
        elif not isinstance(camera, Camera):
            raise TypeError(f"camera must be a Camera, got {type(camera).__name__}: pass the "
                            "view as Camera(...) or by keyword (screen_size=..., ...)")
        unknown = sorted(set(keywords) - set(cls.KEYWORDS))
        if unknown:
            raise TypeError(f"SARRenderer got unexpected keyword arguments {unknown}; expected "
                            f"camera=Camera(...), dim, force_scale, grid_spacing, shadows or one "
                            f"of {sorted(cls.KEYWORDS)}")
        if not keywords:
            return camera
        return dataclasses.replace(camera, **{cls.KEYWORDS[k]: v for k, v in keywords.items()})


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
    """Draws a SAR system (a tree of point masses joined by rods) with pygame, in 2D or 3D.

    The dimension is that of the positions given to :meth:`render`: ``Q`` of shape ``(n, 2)``
    draws the planar view (x right, y up), ``(n, 3)`` the perspective view (z up), unless ``dim``
    fixes it.

    The 3D view is a pinhole camera that looks at the *target* (the root when ``follow_leader``,
    else the world origin, as the 2D view's centre) from ``camera_distance`` metres away, in the
    direction ``(cos e cos a, cos e sin a, sin e)`` from the target (a the azimuth about +z from
    +x, e the elevation), with the screen's right along ``(-sin a, cos a, 0)``. Its focal length
    is ``scale * camera_distance`` pixels, so that anything at the target's depth is drawn at the
    2D view's ``scale`` (pixels per metre) and with the 2D sizes; nearer things are larger, by
    ``camera_distance / depth``. With the defaults (a = -60 deg, e = 20 deg, distance
    ``3 * world_extent``, a field of view of about 37 deg across the shorter screen side) the
    robot is framed as in 2D, seen from the front (-y) right and slightly above.

    Args:
        tree: the robot's :class:`~sar_gym.graph.Tree` (or its ``parents``, which must form one):
            node 0 is the root, the leader; edge ``j`` joins ``parents[j + 1]`` to ``j + 1``.
        lengths: ``(n - 1,)`` rod lengths in metres, used to size the default view.
        render_mode: ``"human"`` (a window, :meth:`render` returns ``None``) or ``"rgb_array"``
            (an off-screen surface, :meth:`render` returns the frame).
        fps: frame rate the ``"human"`` window is paced at (``clock.tick(fps)``); ``0`` means
            unpaced. Unused by ``"rgb_array"``.
        camera: the view, a :class:`Camera` (default ``Camera()``): the frame's size, the world's
            extent shown, whether it follows the leader and, in 3D, the camera's azimuth,
            elevation and distance and the grid's height. Its fields can also be given by the
            renderer's keyword names of old (``screen_size``, ``world_extent``,
            ``follow_leader``, ``camera_azimuth``, ``camera_elevation``, ``camera_distance``,
            ``ground_z``), which override the record's.
        force_scale: metres of arrow per newton. Default (``None``): automatic,
            ``world_extent / (4 * max(1, largest |force| seen so far))``, so the longest arrow is
            at most a quarter of the half-width and the scale never grows between frames.
        grid_spacing: grid pitch in metres. Default: the largest 1-2-5 step not above a twelfth
            of the view width (0.1 m for the five-link system).
        dim: 2 or 3 to accept only positions of that dimension; ``None`` (default): either, taken
            from the shape of ``Q`` at every :meth:`render`.
        shadows: 3D only: draw faint shadows, cast straight down onto the grid's plane, of the
            rods and masses above it (default ``True``): they show heights and where over the
            ground the robot is.

    Attributes:
        camera: the :class:`Camera` drawn through; its defaults resolved into ``world_extent``
            and ``camera_distance`` (metres) and its other fields mirrored as ``screen_size``,
            ``follow_leader``, ``camera_azimuth``, ``camera_elevation`` and ``ground_z``.
        camera_basis: ``(3, 3)`` rows: the camera's right, up and back (target to camera) unit
            vectors in world coordinates.
        focal_length: the 3D view's focal length in pixels.

    Raises:
        ValueError: on an unknown render mode, a malformed tree, mismatched ``lengths`` or a
            non-positive size.
        TypeError: on a ``camera`` that is not a :class:`Camera` or an unknown keyword.
    """

    def __init__(
        self,
        tree: Tree | ArrayLike,
        lengths: ArrayLike,
        render_mode: str,
        fps: float,
        camera: Camera | None = None,
        *,
        force_scale: float | None = None,
        grid_spacing: float | None = None,
        dim: int | None = None,
        shadows: bool = True,
        **view: Any,
    ) -> None:
        camera = Camera.from_keywords(camera, **view)  # validates the view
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
        width, height = camera.screen_size
        self.screen_size: tuple[int, int] = (width, height)
        if not np.isfinite(fps) or fps < 0:
            raise ValueError(f"fps must be finite and >= 0, got {fps}")
        self.render_mode: str = render_mode
        self.fps: float = float(fps)

        depth = np.zeros(self.n_nodes)
        for i in self.order[1:]:
            depth[i] = depth[self.parents[i]] + ell[i - 1]
        self.reach: float = float(depth.max())  # longest root-to-leaf path, metres
        world_extent = 1.2 * self.reach if camera.world_extent is None else camera.world_extent
        self.world_extent: float = float(world_extent)
        self.follow_leader: bool = camera.follow_leader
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

        # The 3D camera.
        if dim is not None and dim not in (2, 3):
            raise ValueError(f"dim must be 2, 3 or None, got {dim!r}")
        self.dim: int | None = None if dim is None else int(dim)
        az, el = camera.azimuth, camera.elevation
        self.camera_azimuth: float = az
        self.camera_elevation: float = el
        distance = camera.distance
        if distance is None:
            distance = CAMERA_DISTANCE_FACTOR * self.world_extent
        self.camera_distance: float = float(distance)
        self.ground_z: float | None = None if camera.ground_z is None else float(camera.ground_z)
        self.camera: Camera = dataclasses.replace(camera, world_extent=self.world_extent,
                                                  distance=self.camera_distance)
        self.shadows: bool = bool(shadows)
        a, e = np.radians(az), np.radians(el)
        back = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        right = np.array([-np.sin(a), np.cos(a), 0.0])
        self.camera_basis: NDArray[np.float64] = np.stack([right, np.cross(back, right), back])
        self.focal_length: float = self.scale * self.camera_distance
        self._near: float = _NEAR_FACTOR * self.camera_distance
        self._fade_depth: float = max(2.0 * self.reach, 0.5 * self.camera_distance)
        self._small_font_px: int = max(12, round(16 * unit))
        self._shades: dict[tuple[tuple[int, int, int], int], tuple[int, int, int]] = {}
        self.small_font: Any = None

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
                self.small_font = pygame.font.Font(None, self._small_font_px)
            except Exception:  # no SDL_ttf or no default font: draw without text
                self.font = None
                self.small_font = None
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
        self.small_font = None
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
        return np.zeros(Q.shape[-1])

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
        width: float | None = None,
    ) -> None:
        """Arrow from pixel ``a`` to pixel ``b``: a shaft and a filled triangular head (the shaft
        ``width`` pixels wide, by default the renderer's arrow width)."""
        seg = b - a
        length = float(np.hypot(seg[0], seg[1]))
        if length < 2.0:
            return
        w = self._arrow_w if width is None else width
        along = seg / length
        head_len = min(4.0 * w, 0.45 * length)
        head_half = 0.55 * head_len
        base = b - along * head_len
        self._thick_line(gfx, surf, a, base + along * 0.5, w, color, caps=False)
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

    def _dim_of(self, Q: ArrayLike) -> int:
        """2 or 3: the constructor's ``dim``, else the number of columns of ``Q``."""
        if self.dim is not None:
            return self.dim
        shape = np.shape(Q)
        if len(shape) == 2 and shape[1] in (2, 3):
            return int(shape[1])
        n = self.n_nodes
        raise ValueError(f"Q must have shape ({n}, 2) or ({n}, 3), got {shape}")

    def _force_scale(self, Fa: NDArray | None, f_l: NDArray | None) -> float:
        """Metres of arrow per newton; updates the largest force seen (auto scale never grows)."""
        mags = []
        if Fa is not None:
            mags.append(np.hypot(Fa[:, 0], Fa[:, 1]) if Fa.shape[1] == 2 else
                        np.linalg.norm(Fa, axis=1))
        if f_l is not None:
            mags.append(np.atleast_1d(np.hypot(f_l[0], f_l[1]) if f_l.size == 2 else
                                      np.linalg.norm(f_l)))
        mag = np.concatenate(mags)  # |force| of every arrow
        mag = mag[np.isfinite(mag)]
        if mag.size:
            self.max_force_seen = max(self.max_force_seen, float(mag.max()))
        scale = self.force_scale
        if scale is None:
            scale = self.world_extent / (4.0 * max(1.0, self.max_force_seen))
        return scale

    _rod_color: ClassVar[dict[int, tuple[int, int, int]]] = {}  # by head node, set per frame

    def render(
        self,
        Q: ArrayLike,
        Qe_desired: ArrayLike | None = None,
        F: ArrayLike | None = None,
        leader_force: ArrayLike | None = None,
        t: float | None = None,
        draw_forces: bool = True,
        contacts: ArrayLike | None = None,
    ) -> NDArray[np.uint8] | None:
        """Draw one frame, planar or in perspective as ``Q`` has 2 or 3 columns.

        Args:
            Q: ``(n, d)`` node positions in metres (node 0 the root, the leader), d = 2 or 3.
            Qe_desired: ``(n - 1, d)`` desired edge vectors Q_e,d (``Rd`` inside), drawn as a
                grey ghost hung from the actual root; ``None`` draws no ghost.
            F: ``(n, d)`` forces at the nodes, drawn as orange arrows; ``None`` draws none.
            leader_force: ``(d,)`` exogenous force f_l on the leader, a red arrow at node 0.
            t: simulation time for the label ``t = 1.23 s``; ``None`` draws no label.
            draw_forces: draw the force arrows (when given).
            contacts: ``(n - 1,)`` flags of the rods in contact, drawn red; ``None``: none.

        Non-finite positions or forces are not an error: what they touch is left out.

        Returns:
            ``"rgb_array"``: the frame, ``(height, width, 3)`` uint8. ``"human"``: ``None``.

        Raises:
            ValueError: if an array has the wrong shape (or ``Q`` not the constructor's ``dim``).
        """
        n = self.n_nodes
        dim = self._dim_of(Q)
        Qa = self._check("Q", Q, (n, dim))
        assert Qa is not None
        Rd = self._check("Qe_desired", Qe_desired, (n - 1, dim))
        Fa = self._check("F", F, (n, dim))
        f_l = self._check("leader_force", leader_force, (dim,))
        hit = (np.zeros(n - 1, dtype=bool) if contacts is None
               else np.asarray(contacts, dtype=bool).reshape(n - 1))
        self._rod_color = {i + 1: (CONTACT if hit[i] else ROD) for i in range(n - 1)}

        pygame = self._ensure_ready()
        gfx = pygame.gfxdraw
        surf = self.screen
        surf.fill(BACKGROUND)
        if dim == 2:
            self._draw_2d(pygame, gfx, surf, Qa, Rd, Fa, f_l, draw_forces)
        else:  # non-finite and far-off points are dropped, not warned about
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                self._draw_3d(pygame, gfx, surf, Qa, Rd, Fa, f_l, draw_forces)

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

    # ------------------------------------------------------------------ 2D

    def _draw_2d(
        self,
        pygame: Any,
        gfx: Any,
        surf: Any,
        Qa: NDArray[np.float64],
        Rd: NDArray[np.float64] | None,
        Fa: NDArray[np.float64] | None,
        f_l: NDArray[np.float64] | None,
        draw_forces: bool,
    ) -> None:
        """The planar view: grid, ghost, rods, arrows and masses."""
        n = self.n_nodes
        center = self._center(Qa)
        self._draw_grid(pygame, surf, center)
        finite = np.all(np.isfinite(Qa), axis=1)
        S = self._to_screen(np.nan_to_num(Qa), center)

        # The desired shape, ghosted, behind everything else.
        Q_ghost = self._ghost_nodes(Qa, Rd, finite)
        if Q_ghost is not None:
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
                self._thick_line(gfx, surf, S[k], S[i], self._rod_w, self._rod_color[i])

        # Force arrows, under the masses so that they leave the discs' rims.
        if draw_forces:
            for i, tip, color in self._force_arrows(Qa, finite, Fa, f_l):
                self._arrow(gfx, surf, S[i], self._to_screen(tip, center), color)

        # Masses: followers, then the leader on top.
        for i in range(1, n):
            if finite[i]:
                self._disc(gfx, surf, S[i], self._node_r, FOLLOWER_EDGE)
                self._disc(gfx, surf, S[i], self._node_r - 1.5, FOLLOWER)
        if finite[0]:
            self._disc(gfx, surf, S[0], self._leader_r, LEADER_RING)
            self._disc(gfx, surf, S[0], self._leader_r - self._ring_w, LEADER_FILL)

    # ------------------------------------------------------------------ both views

    def _ghost_nodes(self, Qa: NDArray[np.float64], Rd: NDArray[np.float64] | None,
                     finite: NDArray[np.bool_]) -> NDArray[np.float64] | None:
        """The desired shape's nodes hung from the actual root, or None (no shape, or no root)."""
        if Rd is None or not finite[0]:
            return None
        return self.tree.nodes_from_edges(Rd, root=Qa[0])

    def _force_arrows(self, Qa: NDArray[np.float64], finite: NDArray[np.bool_],
                      Fa: NDArray[np.float64] | None, f_l: NDArray[np.float64] | None
                      ) -> list[tuple[int, NDArray[np.float64], tuple[int, int, int]]]:
        """The force arrows to draw, (node, tip in world coordinates, colour): F[i] at every
        finite node, then f_l at the leader, on one shared scale."""
        if Fa is None and f_l is None:
            return []
        scale = self._force_scale(Fa, f_l)
        arrows = []
        if Fa is not None:
            for i in range(self.n_nodes):
                if finite[i] and np.all(np.isfinite(Fa[i])):
                    arrows.append((i, Qa[i] + scale * Fa[i], FORCE))
        if f_l is not None and finite[0] and np.all(np.isfinite(f_l)):
            arrows.append((0, Qa[0] + scale * f_l, LEADER_FORCE))
        return arrows

    # ------------------------------------------------------------------ 3D

    def project(
        self, points: ArrayLike, center: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The 3D view of world points ``(..., 3)``: their pixel coordinates ``(..., 2)`` (x right,
        y down; NaN at or behind the near plane) and their depths ``(...)`` in metres along the
        viewing axis (the target, ``center``, default the origin, is at ``camera_distance``)."""
        P = np.asarray(points, dtype=np.float64)
        c = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
        rel = P - c
        xc, yc = rel @ self.camera_basis[0], rel @ self.camera_basis[1]
        depth = self.camera_distance - rel @ self.camera_basis[2]
        width, height = self.screen_size
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(depth > self._near, self.focal_length / depth, np.nan)
        px = np.stack([width / 2.0 + xc * k, height / 2.0 - yc * k], axis=-1)
        return px, depth

    def _project_segments(
        self,
        P0: NDArray[np.float64],
        P1: NDArray[np.float64],
        center: NDArray[np.float64],
        margin: float | None = None,
    ) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """World segments ``(m, 3)`` to pixel segments ``(m, 2)``, clipped to the near plane and
        to the screen grown by ``margin`` pixels (default: one screen size on every side, which
        keeps gfxdraw's coordinates in 16 bits): ``(a, b, depth_a, depth_b, ok)``, ``ok`` false
        where nothing is left (or an end is not finite)."""
        B = self.camera_basis
        D, near = self.camera_distance, self._near
        r0, r1 = P0 - center, P1 - center
        c0 = np.stack([r0 @ B[0], r0 @ B[1], D - r0 @ B[2]], axis=-1)
        c1 = np.stack([r1 @ B[0], r1 @ B[1], D - r1 @ B[2]], axis=-1)
        ok = np.all(np.isfinite(c0), axis=1) & np.all(np.isfinite(c1), axis=1)
        c0, c1 = np.where(ok[:, None], c0, D), np.where(ok[:, None], c1, D)
        d0, d1 = c0[:, 2], c1[:, 2]
        ok &= (d0 > near) | (d1 > near)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip((near - d0) / (d1 - d0), 0.0, 1.0)
        cut = c0 + t[:, None] * (c1 - c0)
        c0 = np.where((d0 <= near)[:, None], cut, c0)
        c1 = np.where((d1 <= near)[:, None], cut, c1)
        c0[:, 2] = np.maximum(c0[:, 2], near)
        c1[:, 2] = np.maximum(c1[:, 2], near)
        width, height = self.screen_size
        f = self.focal_length
        a = np.stack([width / 2.0 + f * c0[:, 0] / c0[:, 2],
                      height / 2.0 - f * c0[:, 1] / c0[:, 2]], axis=-1)
        b = np.stack([width / 2.0 + f * c1[:, 0] / c1[:, 2],
                      height / 2.0 - f * c1[:, 1] / c1[:, 2]], axis=-1)
        # Liang-Barsky against the grown screen.
        margin = float(max(width, height)) if margin is None else float(margin)
        lo, hi = (-margin, -margin), (width + margin, height + margin)
        d = b - a
        t0, t1 = np.zeros(len(a)), np.ones(len(a))
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(2):
                for p, q in ((-d[:, k], a[:, k] - lo[k]), (d[:, k], hi[k] - a[:, k])):
                    ok &= ~((p == 0) & (q < 0))
                    r = q / p
                    t0 = np.where(p < 0, np.maximum(t0, r), t0)
                    t1 = np.where(p > 0, np.minimum(t1, r), t1)
        ok &= t0 <= t1
        a, b = a + t0[:, None] * d, a + t1[:, None] * d
        dd = c1[:, 2] - c0[:, 2]  # depths at the cut ends: linear in the screen parameter
        return a, b, c0[:, 2] + t0 * dd, c0[:, 2] + t1 * dd, ok

    def _shade(self, color: tuple[int, int, int], depth: float) -> tuple[int, int, int]:
        """``color`` faded towards the background with depth beyond the target's (aerial
        perspective): unchanged at and in front of the target, ``_FADE_MAX`` at the far end
        (in 64 steps, cached)."""
        level = (depth - self.camera_distance) / self._fade_depth
        if not level > 0.0:
            return color
        key = (color, min(64, math.ceil(64.0 * level)))
        shaded = self._shades.get(key)
        if shaded is None:
            a = _FADE_MAX * key[1] / 64.0
            shaded = tuple(round(c + (bg - c) * a) for c, bg in zip(color, BACKGROUND, strict=True))
            self._shades[key] = shaded
        return shaded

    @staticmethod
    def _tapered_line(
        gfx: Any,
        surf: Any,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        wa: float,
        wb: float,
        color: tuple[int, int, int],
        cap_a: bool = True,
        cap_b: bool = True,
    ) -> None:
        """Anti-aliased line ``wa`` pixels wide at ``a`` and ``wb`` at ``b``, with round caps
        (where asked for and at least 3 pixels wide)."""
        ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
        length = math.hypot(bx - ax, by - ay)
        if length < 1e-9:
            SARRenderer._disc(gfx, surf, a, max(wa, wb) / 2.0, color)
            return
        nx, ny = (ay - by) / length, (bx - ax) / length
        ha, hb = wa / 2.0, wb / 2.0
        quad = [(ax + nx * ha, ay + ny * ha), (bx + nx * hb, by + ny * hb),
                (bx - nx * hb, by - ny * hb), (ax - nx * ha, ay - ny * ha)]
        gfx.aapolygon(surf, quad, color)
        gfx.filled_polygon(surf, quad, color)
        if cap_a and wa >= 3:
            SARRenderer._disc(gfx, surf, a, wa / 2.0, color)
        if cap_b and wb >= 3:
            SARRenderer._disc(gfx, surf, b, wb / 2.0, color)

    def _camera_to_world(
        self, xyd: NDArray[np.float64], center: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Camera coordinates ``(..., 3)`` (right, up, depth) back to world points."""
        B = self.camera_basis
        return (center + xyd[..., :1] * B[0] + xyd[..., 1:2] * B[1]
                + (self.camera_distance - xyd[..., 2:3]) * B[2])

    def _ground_footprint(
        self, gz: float, depth_max: float, center: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Where the view, from the near plane to ``depth_max``, meets the plane z = ``gz``: the
        points ``(k, 3)`` where the edges of that frustum cross the plane (none if it does not)."""
        width, height = self.screen_size
        f = self.focal_length
        rays = np.array([[-width, height], [width, height], [width, -height], [-width, -height]])
        rays = np.concatenate([rays / (2.0 * f), np.ones((4, 1))], axis=1)  # (x, y) per depth
        near = self._camera_to_world(self._near * rays, center)
        far = self._camera_to_world(depth_max * rays, center)
        edges = [(near[i], near[(i + 1) % 4]) for i in range(4)]
        edges += [(far[i], far[(i + 1) % 4]) for i in range(4)]
        edges += [(near[i], far[i]) for i in range(4)]
        out = []
        for p, q in edges:
            hp, hq = p[2] - gz, q[2] - gz
            if hp == 0.0:
                out.append(p)
            if hp * hq < 0.0:
                out.append(p + (q - p) * (hp / (hp - hq)))
        return np.array(out).reshape(-1, 3)

    def _draw_grid_3d(
        self, pygame: Any, surf: Any, center: NDArray[np.float64]
    ) -> float | None:
        """The grid on the plane z = ``ground_z``, fixed to the world, over the part of the plane
        in view; it fades out where its cells get small on screen (far away), and its pitch
        doubles where all of them would (a far-off plane). The lines through the origin (the x
        and y axes) are a shade darker. Returns the height of the plane drawn (``None``: none)."""
        gz = float(center[2]) if self.ground_z is None else self.ground_z
        f = self.focal_length
        p_ref = self.scale * self.grid_spacing  # a 2D cell, in pixels
        p_zero = max(4.0, GRID_ZERO * p_ref)
        p_full = max(GRID_FULL * p_ref, 2.0 * p_zero)
        seen = self._ground_footprint(gz, 1e6 * self.camera_distance, center)
        if not len(seen) and gz != center[2]:
            # The plane is out of view (the camera is under it, looking down, or over it, looking
            # up): draw the grid through the target instead, so that there is always one.
            gz = float(center[2])
            seen = self._ground_footprint(gz, 1e6 * self.camera_distance, center)
        if not len(seen):
            return None
        d_min = float(np.min(self.camera_distance - (seen - center) @ self.camera_basis[2]))
        step = self.grid_spacing
        for _ in range(60):  # the nearest cells in view at full strength
            if f * step / max(d_min, self._near) >= p_full:
                break
            step *= 2.0
        seen = self._ground_footprint(gz, f * step / p_zero, center)
        if not len(seen):
            return gz
        lo, hi = seen[:, :2].min(axis=0), seen[:, :2].max(axis=0)
        while np.sum((hi - lo) / step) > 400:  # a few hundred lines at most
            step *= 2.0
        P0, P1, is_axis, line_ids = [], [], [], []
        k0_count = 0  # lines of the first family, so that line ids are unique
        for axis in (0, 1):
            k = np.arange(int(np.ceil(lo[axis] / step)), int(np.floor(hi[axis] / step)) + 1)
            if not k.size:
                continue
            span = hi[1 - axis] - lo[1 - axis]
            pieces = int(np.clip(np.ceil(span / (2.0 * step)), 1, 64))  # each faded by its depth
            pts = np.empty((k.size, pieces + 1, 3))
            pts[..., axis] = (k * step)[:, None]
            pts[..., 1 - axis] = np.linspace(lo[1 - axis], hi[1 - axis], pieces + 1)
            pts[..., 2] = gz
            P0.append(pts[:, :-1].reshape(-1, 3))
            P1.append(pts[:, 1:].reshape(-1, 3))
            is_axis.append(np.repeat(k == 0, pieces))
            line_ids.append(np.repeat(np.arange(k.size) + (k0_count if axis else 0), pieces))
            k0_count = k.size
        if not P0:
            return gz
        A, B = np.concatenate(P0), np.concatenate(P1)
        axis_mask, line_id = np.concatenate(is_axis), np.concatenate(line_ids)
        a, b, da, db, ok = self._project_segments(A, B, center, margin=2.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            cell_px = f * step / (0.5 * (da + db))
        alpha = np.clip((cell_px - p_zero) / (p_full - p_zero), 0.0, 1.0)
        alpha = np.ceil(alpha * 8.0) / 8.0  # eight shades, so that runs of pieces merge
        base = np.where(axis_mask[:, None], np.array(AXES, float), np.array(GRID, float))
        bg = np.array(BACKGROUND, dtype=np.float64)
        colors = np.rint(bg + (base - bg) * alpha[:, None]).astype(int)
        draw = ok & (alpha > 0.0)
        # Merge each line's consecutive pieces of one shade (collinear on screen) into one.
        idx = np.nonzero(draw)[0]
        if not idx.size:
            return gz
        prev = np.r_[-2, idx[:-1]]
        joins = ((prev == idx - 1) & (line_id[idx] == line_id[np.maximum(prev, 0)])
                 & np.all(colors[idx] == colors[np.maximum(prev, 0)], axis=1)
                 & np.all(np.abs(a[idx] - b[np.maximum(prev, 0)]) < 1e-6, axis=1))
        starts = np.nonzero(~joins)[0]
        ends = np.r_[starts[1:], idx.size] - 1
        first, last = idx[starts], idx[ends]
        order = np.argsort(axis_mask[first], kind="stable")  # the axes over the grid
        first, last = first[order], last[order]
        aaline = pygame.draw.aaline
        for col, p, q in zip(
            map(tuple, colors[first].tolist()), a[first].tolist(), b[last].tolist(), strict=True
        ):
            aaline(surf, col, p, q)
        return gz

    def _draw_shadows(
        self,
        gfx: Any,
        surf: Any,
        Qa: NDArray[np.float64],
        finite: NDArray[np.bool_],
        center: NDArray[np.float64],
        gz: float,
    ) -> None:
        """Faint shadows on the plane z = ``gz``, cast straight down by what is above it (a light
        overhead): thin lines for the rods, flat ellipses for the masses."""
        D = self.camera_distance
        cam = center + D * self.camera_basis[2]
        if cam[2] <= gz:
            return  # the camera is under the plane: its top side is not seen
        above = finite & (Qa[:, 2] >= gz)
        P0, P1 = [], []
        for i in self.order[1:]:
            k = self.parents[i]
            if not (finite[i] and finite[k]) or not (above[i] or above[k]):
                continue
            p, q = Qa[k].copy(), Qa[i].copy()
            if not above[k]:  # keep the part above the plane
                p = p + (q - p) * ((gz - p[2]) / (q[2] - p[2]))
            elif not above[i]:
                q = q + (p - q) * ((gz - q[2]) / (p[2] - q[2]))
            p[2] = q[2] = gz
            P0.append(p)
            P1.append(q)
        w = max(1.5, 0.7 * self._rod_w)
        if P0:
            a, b, da, db, ok = self._project_segments(np.array(P0), np.array(P1), center)
            for j in np.nonzero(ok)[0]:
                self._tapered_line(gfx, surf, a[j], b[j], w * D / da[j], w * D / db[j], SHADOW)
        S = Qa[above].copy()
        if not len(S):
            return
        S[:, 2] = gz
        px, depth = self.project(S, center)
        radii = np.where(np.nonzero(above)[0] == 0, self._leader_r, self._node_r) * D / depth
        for c, r, p in zip(px, radii, S, strict=True):
            if not np.all(np.isfinite(c)) or r > 4.0 * max(self.screen_size):
                continue
            if np.any(np.abs(c) > _PIXEL_LIMIT - r):
                continue
            ray = p - cam
            flat = abs(ray[2]) / float(np.linalg.norm(ray))  # sine of the view's grazing angle
            x, y = round(float(c[0])), round(float(c[1]))
            rx, ry = max(1, round(0.9 * r)), max(1, round(0.9 * r * flat))
            gfx.aaellipse(surf, x, y, rx, ry, SHADOW)
            gfx.filled_ellipse(surf, x, y, rx, ry, SHADOW)

    def _draw_origin_axes(self, gfx: Any, surf: Any, center: NDArray[np.float64]) -> None:
        """Short x, y and z axes at the world origin, labelled when a font is available."""
        length = 0.3 * self.world_extent
        origin = np.zeros((3, 3))
        tips = length * np.eye(3)
        a, b, da, _, ok = self._project_segments(origin, tips, center)
        for j, name in enumerate("xyz"):
            if not ok[j]:
                continue
            w = max(1.5, 0.35 * self._rod_w * self.camera_distance / max(da[j], self._near))
            self._tapered_line(gfx, surf, a[j], b[j], w, w, AXES_3D)
            if self.small_font is not None:
                try:
                    label = self.small_font.render(name, True, AXES_3D, BACKGROUND)
                    seg = b[j] - a[j]
                    nrm = float(np.hypot(seg[0], seg[1]))
                    off = seg / nrm * 9.0 if nrm > 1e-6 else np.zeros(2)
                    pos = b[j] + off - 0.5 * np.array(label.get_size())
                    surf.blit(label, (round(pos[0]), round(pos[1])))
                except Exception:  # font subsystem gone: skip the labels
                    self.small_font = None

    def _tree_items(
        self,
        Qn: NDArray[np.float64],
        ok: NDArray[np.bool_],
        center: NDArray[np.float64],
        ghost: bool,
        items: list[tuple[float, int, str, tuple]],
    ) -> None:
        """Append the rods (cut into pieces, each sorted by its own depth) and the masses of the
        tree at positions ``Qn`` to the painter's list ``items``: ``(depth, seq, kind, args)``."""
        D = self.camera_distance
        node_r = self._ghost_r if ghost else self._node_r
        r_world = node_r / self.scale  # a mass is a sphere of this radius, in metres
        child = self.order[1:]
        child = child[ok[child] & ok[self.parents[child]]]
        if child.size:
            tail, rod = Qn[self.parents[child]], Qn[child] - Qn[self.parents[child]]
            with np.errstate(invalid="ignore", over="ignore"):
                m = np.ceil(np.linalg.norm(rod, axis=1) / (2.0 * r_world))
            m = np.where(np.isfinite(m), np.clip(m, 1, 8), 1).astype(np.int64)  # pieces per rod
            which = np.repeat(np.arange(child.size), m)
            piece = np.arange(which.size) - np.repeat(np.cumsum(m) - m, m)
            s0, s1 = piece / m[which], (piece + 1) / m[which]
            P0 = tail[which] + s0[:, None] * rod[which]
            P1 = tail[which] + s1[:, None] * rod[which]
            cap_a, cap_b = piece == 0, piece == m[which] - 1  # round caps at rod ends only
            a, b, da, db, seg_ok = self._project_segments(P0, P1, center)
            width = (self._ghost_w if ghost else self._rod_w) * D
            sel = np.nonzero(seg_ok)[0]
            rod_of = child[which[sel]].tolist()  # each piece's rod, by its head node
            for w, (pa, pb, wa, wb, key, ca, cb) in enumerate(zip(
                a[sel].tolist(), b[sel].tolist(), (width / da[sel]).tolist(),
                (width / db[sel]).tolist(), (0.5 * (da[sel] + db[sel])).tolist(),
                cap_a[sel].tolist(), cap_b[sel].tolist(), strict=True,
            )):
                items.append((key, len(items), "rod", (pa, pb, wa, wb, ca, cb, rod_of[w])))
        px, depth = self.project(Qn, center)
        for i in range(self.n_nodes):
            if ghost and i == 0:
                continue  # the ghost's root is the leader itself
            if ok[i] and np.all(np.isfinite(px[i])):
                leader = i == 0 and not ghost
                r = (self._leader_r if leader else node_r) * D / depth[i]
                if r > 4.0 * max(self.screen_size) or np.any(np.abs(px[i]) > _PIXEL_LIMIT - r):
                    continue  # off-screen, or so near the camera that it would fill it
                key = depth[i] - (self._leader_r if leader else node_r) / self.scale
                items.append((key, len(items), "leader" if leader else "node", (px[i], r)))

    def _draw_items(
        self, gfx: Any, surf: Any, items: list[tuple[float, int, str, tuple]], ghost: bool
    ) -> None:
        """Draw a painter's list far to near (ties in the order they were added)."""
        D = self.camera_distance
        for depth, _, kind, args in sorted(items, key=lambda it: (-it[0], it[1])):
            s = D / depth
            if kind == "rod":
                a, b, wa, wb, cap_a, cap_b, head = args
                color = GHOST if ghost else self._rod_color.get(head, ROD)
                self._tapered_line(gfx, surf, a, b, wa, wb, self._shade(color, depth), cap_a,
                                   cap_b)
            elif kind == "node":
                c, r = args
                if ghost:
                    self._disc(gfx, surf, c, r, self._shade(GHOST, depth))
                    continue
                self._disc(gfx, surf, c, r, self._shade(FOLLOWER_EDGE, depth))
                self._disc(gfx, surf, c, r - 1.5 * s, self._shade(FOLLOWER, depth))
                if r >= 6.0:  # a highlight, up-left, to read as a sphere
                    self._disc(gfx, surf, c - 0.38 * r, 0.24 * r,
                               self._shade(FOLLOWER_HIGHLIGHT, depth))
            elif kind == "leader":
                c, r = args
                self._disc(gfx, surf, c, r, self._shade(LEADER_RING, depth))
                self._disc(gfx, surf, c, r - self._ring_w * s, self._shade(LEADER_FILL, depth))
            else:  # "arrow"
                a, b, color = args
                self._arrow(gfx, surf, a, b, self._shade(color, depth),
                            width=max(1.5, self._arrow_w * s))

    def _draw_3d(
        self,
        pygame: Any,
        gfx: Any,
        surf: Any,
        Qa: NDArray[np.float64],
        Rd: NDArray[np.float64] | None,
        Fa: NDArray[np.float64] | None,
        f_l: NDArray[np.float64] | None,
        draw_forces: bool,
    ) -> None:
        """The perspective view: ground grid, origin axes, ghost, then rods, arrows and masses
        far to near."""
        center = self._center(Qa)
        gz = self._draw_grid_3d(pygame, surf, center)
        self._draw_origin_axes(gfx, surf, center)
        finite = np.all(np.isfinite(Qa), axis=1)
        if self.shadows and gz is not None:
            self._draw_shadows(gfx, surf, Qa, finite, center, gz)

        # The desired shape, ghosted, behind everything else (sorted among itself).
        Q_ghost = self._ghost_nodes(Qa, Rd, finite)
        if Q_ghost is not None:
            ghost_items: list[tuple[float, int, str, tuple]] = []
            self._tree_items(Q_ghost, np.all(np.isfinite(Q_ghost), axis=1), center, True,
                             ghost_items)
            self._draw_items(gfx, surf, ghost_items, ghost=True)

        items: list[tuple[float, int, str, tuple]] = []
        # Force arrows: each sorted at its mean depth but never in front of its own mass, so that
        # (as in 2D) it leaves the disc's rim unless it points at the camera.
        arrows = self._force_arrows(Qa, finite, Fa, f_l) if draw_forces else []
        if arrows:
            base, tip, colors = zip(*arrows, strict=True)
            idx = np.array(base)
            a, b, da, db, ok = self._project_segments(Qa[idx], np.array(tip), center)
            _, node_depth = self.project(Qa[idx], center)
            for j in np.nonzero(ok)[0]:
                r = (self._leader_r if idx[j] == 0 else self._node_r) / self.scale
                key = max(0.5 * (da[j] + db[j]), node_depth[j] - r)
                items.append((key, -1, "arrow", (a[j], b[j], colors[j])))
        self._tree_items(Qa, finite, center, False, items)
        self._draw_items(gfx, surf, items, ghost=False)

