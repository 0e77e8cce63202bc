"""Synthetic cities and rendering: determinism per seed, plausible content, speed-relevant shapes."""

import numpy as np
import pytest

from localize.formats import Camera
from localize.taxonomy import UAV_CLASSES, WORLD_CLASSES
from pipelines.synth import make_city, make_flight, render_flight


@pytest.fixture(scope="module")
def city():
    return make_city(400, 500, mpp=1.0, seed=11)


def test_city_determinism_and_content(city):
    again = make_city(400, 500, mpp=1.0, seed=11)
    other = make_city(400, 500, mpp=1.0, seed=12)
    np.testing.assert_array_equal(city.map.labels, again.map.labels)
    np.testing.assert_array_equal(city.heights, again.heights)
    np.testing.assert_array_equal(city.rgb, again.rgb)
    np.testing.assert_array_equal(city.vehicles, again.vehicles)
    assert (city.map.labels != other.map.labels).mean() > 0.2
    assert city.map.classes == WORLD_CLASSES and city.map.labels.dtype == np.uint8
    frac = np.bincount(city.map.labels.ravel(), minlength=5) / city.map.labels.size
    assert frac[WORLD_CLASSES.index("building")] > 0.1 and frac[WORLD_CLASSES.index("road")] > 0.08
    assert frac[WORLD_CLASSES.index("ground")] > 0.1 and frac[WORLD_CLASSES.index("vegetation")] > 0.01
    b = city.map.labels == WORLD_CLASSES.index("building")
    assert np.array_equal(b, city.heights > 0) and np.array_equal(b, city.instances > 0)
    assert 5 <= city.heights[b].min() and city.heights.max() <= 40
    assert len(city.vehicles) > 10 and city.rgb.shape == (400, 500, 3)


def test_render_flight_determinism_and_classes(city):
    cam = Camera(128, 96, 60.0)
    gt, _ = make_flight(city.map, 6, seed=1, altitude=120.0, camera=cam)
    a, fa = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles, rgb=city.rgb,
                          noise="medium", rng=np.random.default_rng(4))
    b, fb = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles, rgb=city.rgb,
                          noise="medium", rng=np.random.default_rng(4))
    c = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles, noise="medium",
                      rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fa, fb)
    assert a.shape == (6, 96, 128) and fa.shape == (6, 96, 128, 3) and a.dtype == np.uint8
    assert not np.array_equal(a, c)
    # the RGB sensor noise has its own stream: the same seed gives the same labels without RGB
    d = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles, noise="medium",
                      rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a, d)
    clean = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles)
    present = set(np.unique(clean).tolist())
    for name in ("roof", "wall", "ground", "road", "vehicle"):
        assert UAV_CLASSES.index(name) in present, name
    assert 255 not in present  # the track keeps the footprint inside the map
