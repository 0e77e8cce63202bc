"""AUV world: catalog footprints, CSV reader errors, arena generator, ray casting."""

import math

import numpy as np
import pytest

from localize.auv.raycast import cast_rays
from localize.auv.world import (CLASS_INDEX, ArenaConfig, Catalog, Primitives, generate_arena, read_catalog,
                                write_catalog)
from localize.formats import FormatError

EAST = math.pi / 2  # pose convention: direction (sin a, -cos a) -> +x
SOUTH = math.pi  # +y (y points down)


def prims(circles=(), segments=()):
    c = np.asarray(circles, float).reshape(-1, 3)
    s = np.asarray(segments, float).reshape(-1, 4)
    return Primitives(c, np.arange(len(c)), s, np.arange(len(s)))


def cast1(origin, angle, p, max_range=20.0):
    return float(cast_rays(np.array([origin], float), np.array([[angle]]), p, max_range)[0, 0])


# ------------------------------------------------------------------ ray casting, exact geometry
def test_ray_hits_circle_at_known_distance():
    p = prims(circles=[(5.0, 0.0, 1.0)])
    assert cast1((0, 0), EAST, p) == pytest.approx(4.0, abs=1e-12)
    # tangent-ish offset: circle at (5, 0.6): hit at x = 5 - sqrt(1 - 0.36)
    p = prims(circles=[(5.0, 0.6, 1.0)])
    assert cast1((0, 0), EAST, p) == pytest.approx(5.0 - math.sqrt(1 - 0.36), abs=1e-12)


def test_ray_from_inside_circle_exits():
    p = prims(circles=[(0.0, 0.0, 2.0)])
    assert cast1((0.5, 0), EAST, p) == pytest.approx(1.5, abs=1e-12)


def test_ray_hits_segment_at_known_distance():
    p = prims(segments=[(3.0, -1.0, 3.0, 1.0)])
    assert cast1((0, 0), EAST, p) == pytest.approx(3.0, abs=1e-12)
    # 45 degrees between +x and +y (south-east) hits the segment x + y = 4 at distance 4 / sqrt(2)
    p = prims(segments=[(4.0, 0.0, 0.0, 4.0)])
    assert cast1((0, 0), 3 * math.pi / 4, p) == pytest.approx(4 / math.sqrt(2), abs=1e-12)


def test_miss_and_out_of_range_give_max_range():
    p = prims(circles=[(5.0, 0.0, 1.0)], segments=[(3.0, 2.0, 3.0, 4.0)])
    assert cast1((0, 0), SOUTH, p, 10.0) == 10.0  # nothing below
    assert cast1((0, 0), -EAST, p, 10.0) == 10.0  # behind the ray
    assert cast1((0, 0), EAST, p, 3.5) == 3.5  # circle beyond max range
    # parallel segment never hit
    assert cast1((0, 0), EAST, prims(segments=[(1.0, 0.5, 6.0, 0.5)]), 10.0) == 10.0


def test_ray_along_a_segment_hits_its_nearer_end():
    """A ray running exactly along a segment (an axis-aligned pipe seen end on) hits its near end; it
    used to pass through (parallel rays were all dropped). Review finding."""
    pipe = prims(segments=[(20.0, 22.0, 20.0, 18.0)])
    assert cast1((20.0, 30.0), 0.0, pipe, 15.0) == pytest.approx(8.0)  # heading up (-y): meets y = 22
    assert cast1((20.0, 30.0), 0.0, prims(segments=[(20.0, 18.0, 20.0, 22.0)]), 15.0) == pytest.approx(8.0)
    assert cast1((20.0, 20.0), 0.0, pipe, 15.0) == 0.0  # starting on it
    assert cast1((20.0, 10.0), 0.0, pipe, 15.0) == 15.0  # the segment behind the ray
    assert cast1((20.5, 30.0), 0.0, pipe, 15.0) == 15.0  # parallel beside it: a miss


def test_ray_aimed_at_a_box_corner_hits_it():
    """Rays aimed exactly at a shared corner of a box's walls, entering the box there, hit the corner:
    rounding once let 1 in 70 of them slip between the two walls (no tolerance on the segment ends)."""
    rng = np.random.default_rng(0)
    n = 0
    for h in rng.uniform(-math.pi, math.pi, 40):
        cat = Catalog(np.array([CLASS_INDEX["box"]]), np.array([[25.0, 25.0]]), np.array([h]), np.array([3.0]),
                      np.array([2.0]))
        prims = cat.primitives()
        o = rng.uniform(15, 35, (50, 2))
        for corner in prims.segments[:, :2]:
            d = corner - o
            dist = np.hypot(d[:, 0], d[:, 1])
            got = cast_rays(o, np.arctan2(d[:, 0], -d[:, 1])[:, None], prims, 30.0)[:, 0]
            # from outside the box nothing is nearer than the corner on the way to it, and nothing beyond
            # it is hit first: the corner is the hit
            assert np.all(got <= dist + 1e-6)
            n += dist.size
    assert n == 40 * 50 * 4  # a box: four walls, four corners


def test_nearest_primitive_wins():
    p = prims(circles=[(8.0, 0.0, 1.0)], segments=[(5.0, -1.0, 5.0, 1.0)])
    assert cast1((0, 0), EAST, p) == pytest.approx(5.0)


def _loop_cast(o, a, p, max_range):
    """Scalar reference, one ray and one primitive at a time."""
    best = max_range
    d = (math.sin(a), -math.cos(a))
    for cx, cy, r in p.circles:
        fx, fy = o[0] - cx, o[1] - cy
        b = d[0] * fx + d[1] * fy
        disc = b * b - (fx * fx + fy * fy - r * r)
        if disc >= 0:
            for t in (-b - math.sqrt(disc), -b + math.sqrt(disc)):
                if t >= 0:
                    best = min(best, t)
                    break
    for x0, y0, x1, y1 in p.segments:
        ex, ey = x1 - x0, y1 - y0
        wx, wy = x0 - o[0], y0 - o[1]
        den = d[0] * ey - d[1] * ex
        if abs(den) < 1e-12:
            continue
        t = (wx * ey - wy * ex) / den
        s = (wx * d[1] - wy * d[0]) / den
        if t >= 0 and 0 <= s <= 1:
            best = min(best, t)
    return best


def test_vectorized_cast_equals_loop_and_chunking_is_invisible():
    rng = np.random.default_rng(3)
    p = prims(circles=np.c_[rng.uniform(0, 20, (6, 2)), rng.uniform(0.3, 2, 6)],
              segments=rng.uniform(0, 20, (7, 4)))
    o = rng.uniform(0, 20, (9, 2))
    a = rng.uniform(-np.pi, np.pi, (9, 5))
    full = cast_rays(o, a, p, 12.0)
    small = cast_rays(o, a, p, 12.0, chunk=7)  # one origin per block
    ref = np.array([[_loop_cast(o[i], a[i, j], p, 12.0) for j in range(5)] for i in range(9)])
    np.testing.assert_allclose(full, ref, atol=1e-9)
    np.testing.assert_array_equal(full, small)
    assert (full < 12.0).any() and (full == 12.0).any()  # the case mixes hits and misses


# ------------------------------------------------------------------ footprints and catalog files
def one(name, x=10.0, y=10.0, h=0.0, length=4.0, width=2.0):
    return Catalog(np.array([CLASS_INDEX[name]]), np.array([[x, y]]), np.array([h]), np.array([length]), np.array([width]))


def test_footprints_follow_heading():
    # a box of length 4 (along heading) x width 2, heading 90 deg: long axis along +x
    pr = one("box", h=math.pi / 2).primitives()
    assert pr.segments.shape == (4, 4) and pr.circles.shape == (0, 3)
    xs, ys = pr.segments[:, [0, 2]], pr.segments[:, [1, 3]]
    np.testing.assert_allclose([xs.min(), xs.max(), ys.min(), ys.max()], [8, 12, 9, 11], atol=1e-12)
    pr = one("pillar", length=1.0).primitives()
    np.testing.assert_allclose(pr.circles, [[10, 10, 0.5]])
    pr = one("pipe", h=0.0, length=6.0).primitives()
    np.testing.assert_allclose(sorted(pr.segments[0, [1, 3]]), [7, 13], atol=1e-12)


def test_catalog_roundtrip(tmp_path):
    cat = generate_arena(ArenaConfig(n_objects=12), np.random.default_rng(0))
    write_catalog(tmp_path / "c.csv", cat)
    back = read_catalog(tmp_path / "c.csv")
    np.testing.assert_array_equal(back.cls, cat.cls)
    np.testing.assert_array_equal(back.xy, cat.xy)
    np.testing.assert_array_equal(back.heading, cat.heading)
    np.testing.assert_array_equal(back.length, cat.length)
    np.testing.assert_array_equal(back.width, cat.width)


GOOD = "class,x,y,heading,length,width\npipe,1,2,0.5,4,0\nbox,10,10,0,2,1\n"


@pytest.mark.parametrize("text, words", [
    ("class,x,y,heading,length\npipe,1,2,0,4\n", ["missing column", "width"]),
    ("class,x,y,heading,length,width\npipe,1,2,0,4,0\nsubmarine,1,2,0,4,0\n", ["line 3", "class", "submarine", "pillar"]),
    ("class,x,y,heading,length,width\npipe,1,abc,0,4,0\n", ["line 2", "'y'", "abc", "not a number"]),
    ("class,x,y,heading,length,width\npipe,1,2,0,-4,0\n", ["line 2", "length", "> 0"]),
    ("class,x,y,heading,length,width\nbox,1,2,0,4,0\n", ["line 2", "width", "box"]),
    ("class,x,y,heading,length,width\npipe,1,2,0,4\n", ["line 2", "5 fields"]),
    ("class,x,y,heading,length,width\n", ["no objects"]),
    ("class,x,y,heading,length,width,colour\npipe,1,2,0,4,0,red\n", ["colour"]),
])
def test_catalog_reader_errors_are_clear(tmp_path, text, words):
    f = tmp_path / "cat.csv"
    f.write_text(text)
    with pytest.raises(FormatError) as e:
        read_catalog(f)
    msg = str(e.value)
    assert str(f) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_catalog_reader_accepts_good_file(tmp_path):
    f = tmp_path / "cat.csv"
    f.write_text(GOOD)
    cat = read_catalog(f)
    assert len(cat) == 2 and list(cat.cls) == [CLASS_INDEX["pipe"], CLASS_INDEX["box"]]
    with pytest.raises(FormatError, match="not found"):
        read_catalog(tmp_path / "nope.csv")


# ------------------------------------------------------------------ arena generator
def test_arena_is_seeded_inside_and_keeps_the_path_clear():
    cfg = ArenaConfig(n_objects=30)
    path = np.array([[5.0, 25.0], [45.0, 25.0]])
    a = generate_arena(cfg, np.random.default_rng(7), path)
    b = generate_arena(cfg, np.random.default_rng(7), path)
    np.testing.assert_array_equal(a.xy, b.xy)
    assert len(a) == 30 and len(set(a.cls.tolist())) >= 4  # several classes
    r = a.radius
    assert np.all(a.xy - r[:, None] >= cfg.margin - 1e-9) and np.all(a.xy + r[:, None] <= 50 - cfg.margin + 1e-9)
    dist_to_line = np.where((a.xy[:, 0] >= 5) & (a.xy[:, 0] <= 45), np.abs(a.xy[:, 1] - 25.0), np.inf)
    assert np.all(dist_to_line >= r + cfg.path_clearance - 1e-9)
    d = np.sqrt(((a.xy[:, None] - a.xy[None]) ** 2).sum(-1)) + np.eye(len(a)) * 1e9
    assert np.all(d >= r[:, None] + r[None] + cfg.gap - 1e-9)


def test_arena_that_cannot_fit_says_so():
    with pytest.raises(ValueError, match="n_objects"):
        generate_arena(ArenaConfig(size_x=10, size_y=10, n_objects=50, max_tries=50, position_tries=5), np.random.default_rng(0))
