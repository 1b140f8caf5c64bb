"""No function in sar_gym/ takes more than 12 positional parameters (issue 21, item 4).

Counted with :mod:`ast` over every module of the package: positional-only plus
positional-or-keyword parameters, without a leading ``self`` or ``cls``; keyword-only ones and
``*args``/``**kwargs`` do not count. A function that needs more takes a record (as
:class:`~sar_gym.envs.rendering.SARRenderer` takes a :class:`~sar_gym.envs.rendering.Camera`) or
keyword-only parameters.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sar_gym"
MAX_POSITIONAL = 12


def positional_count(args: ast.arguments) -> int:
    """Positional parameters of a signature, without a leading self or cls."""
    names = [a.arg for a in (*args.posonlyargs, *args.args)]
    if names and names[0] in ("self", "cls"):
        names = names[1:]
    return len(names)


def offenders(source: str, where: str) -> list[str]:
    """``where:line name (count)`` for every function or lambda over :data:`MAX_POSITIONAL`."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            count = positional_count(node.args)
            if count > MAX_POSITIONAL:
                name = getattr(node, "name", "<lambda>")
                found.append(f"{where}:{node.lineno} {name} ({count})")
    return found


def test_the_package_has_modules() -> None:
    modules = sorted(PACKAGE.rglob("*.py"))
    assert PACKAGE / "envs" / "rendering.py" in modules and len(modules) > 20


def test_no_function_takes_more_than_12_positional_parameters() -> None:
    found = [o for p in sorted(PACKAGE.rglob("*.py"))
             for o in offenders(p.read_text(encoding="utf-8"), str(p.relative_to(PACKAGE.parent)))]
    assert not found, (f"functions with more than {MAX_POSITIONAL} positional parameters (take a "
                       f"record or make some keyword-only): {found}")


def test_the_counter_counts_what_it_should() -> None:
    """The check fails where it must: 13 positional parameters offend, wherever they are
    (function, method, lambda, positional-only); self/cls and keyword-only ones are free."""
    p13 = ", ".join(f"a{i}" for i in range(13))
    p12 = ", ".join(f"a{i}" for i in range(12))
    assert offenders(f"def f({p13}): pass", "m") == ["m:1 f (13)"]
    assert offenders(f"class C:\n    def g(self, {p13}): pass", "m") == ["m:2 g (13)"]
    assert offenders(f"h = lambda {p13}: 0", "m") == ["m:1 <lambda> (13)"]
    assert offenders(f"def f(a, /, {p12}): pass", "m") == ["m:1 f (13)"]
    assert offenders(f"class C:\n    def g(self, {p12}): pass", "m") == []
    assert offenders(f"def f({p12}, *rest, b, c, **kw): pass", "m") == []


# -- the renderer's camera record ----------------------------------------------------------------
PARENTS = [-1, 0, 1]
LENGTHS = [0.3, 0.3]


def test_the_renderer_takes_a_camera_record() -> None:
    pytest.importorskip("pygame")
    from sar_gym.envs.rendering import Camera, SARRenderer

    cam = Camera(screen_size=(200, 160), world_extent=0.9, follow_leader=False, azimuth=30.0,
                 elevation=-10.0, distance=2.0, ground_z=None)
    old = dict(screen_size=(200, 160), world_extent=0.9, follow_leader=False, camera_azimuth=30.0,
               camera_elevation=-10.0, camera_distance=2.0, ground_z=None)
    by_record = SARRenderer(PARENTS, LENGTHS, "rgb_array", 50, cam, shadows=False)
    by_keywords = SARRenderer(PARENTS, LENGTHS, "rgb_array", 50, shadows=False, **old)
    try:
        assert by_record.camera == by_keywords.camera == cam
        assert (by_record.camera_azimuth, by_record.camera_distance) == (30.0, 2.0)
        Q = np.array([[0.1, 0.0, 0.2], [0.1, 0.0, -0.1], [0.3, 0.2, -0.3]])
        frame = by_record.render(Q)
        assert frame.shape == (160, 200, 3)
        np.testing.assert_array_equal(frame, by_keywords.render(Q))
    finally:
        by_record.close()
        by_keywords.close()
    # A keyword overrides the record's field; the defaults are resolved on the renderer's copy.
    r = SARRenderer(PARENTS, LENGTHS, "rgb_array", 50, Camera(azimuth=10.0), camera_elevation=5.0)
    assert (r.camera.azimuth, r.camera.elevation) == (10.0, 5.0)
    assert r.camera.world_extent == pytest.approx(1.2 * 0.6) == r.world_extent
    assert r.camera.distance == pytest.approx(3.0 * r.world_extent) == r.camera_distance
    r.close()


@pytest.mark.parametrize(("fields", "named"), [
    ({"screen_size": (0, 10)}, "screen_size"), ({"screen_size": "big"}, "screen_size"),
    ({"world_extent": -1.0}, "world_extent"), ({"elevation": 91.0}, "camera_elevation"),
    ({"azimuth": float("nan")}, "camera_azimuth"), ({"distance": 0.0}, "camera_distance"),
    ({"ground_z": float("inf")}, "ground_z")])
def test_a_bad_camera_is_refused(fields: dict, named: str) -> None:
    from sar_gym.envs.rendering import Camera

    with pytest.raises(ValueError, match=named):
        Camera(**fields)


def test_a_wrong_camera_or_keyword_is_a_type_error() -> None:
    from sar_gym.envs.rendering import SARRenderer

    with pytest.raises(TypeError, match="Camera"):
        SARRenderer(PARENTS, LENGTHS, "rgb_array", 50, (600, 600))  # the old 5th positional
    with pytest.raises(TypeError, match="zoom"):
        SARRenderer(PARENTS, LENGTHS, "rgb_array", 50, zoom=2.0)
