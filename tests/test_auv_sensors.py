"""AUV sensors: detector, object-level semantic likelihood, range scanner and its likelihood."""

import math

import numpy as np
import pytest

from localize.auv.detector import DetectorConfig, Detections, ObjectDetector, confusion_matrix, range_bearing
from localize.auv.sensors import (ObjectLikelihoodConfig, ObjectSensorModel, RangeScanner, ScanLikelihoodConfig,
                                  ScannerConfig, ScanSensorModel)
from localize.auv.world import CLASS_INDEX, CLASSES, ArenaConfig, Catalog, generate_arena
from localize.schema import ConfigError

TRUE = np.array([25.0, 25.0, 0.3])


@pytest.fixture(scope="module")
def catalog():
    cat = generate_arena(ArenaConfig(n_objects=40), np.random.default_rng(1), path=np.array([[20.0, 25.0], [30.0, 25.0]]))
    return cat


def exact_detections(cat, pose, cfg=None):
    det = ObjectDetector(cat, cfg or DetectorConfig(sigma_range=0, sigma_bearing_deg=0, p_detect=1, p_correct_class=1, clutter_rate=0))
    return det.detect(pose, np.random.default_rng(0))


def test_range_bearing_convention():
    # facing east (yaw = 90 deg), a point 3 m east is dead ahead, one 2 m south (y down) is 90 deg to the right
    r, b = range_bearing(np.array([[0.0, 0.0, math.pi / 2]]), np.array([[3.0, 0.0], [0.0, 2.0]]))
    np.testing.assert_allclose(r[0], [3, 2])
    np.testing.assert_allclose(b[0], [0, math.pi / 2], atol=1e-12)


def test_detector_fov_range_seeded(catalog):
    cfg = DetectorConfig(clutter_rate=0.0)
    det = ObjectDetector(catalog, cfg)
    a = det.detect(TRUE, np.random.default_rng(5))
    b = det.detect(TRUE, np.random.default_rng(5))
    np.testing.assert_array_equal(a.range, b.range)
    np.testing.assert_array_equal(a.cls, b.cls)
    assert len(a) > 0
    assert np.all(np.abs(a.bearing) <= math.radians(cfg.fov_deg) / 2 + 5 * math.radians(cfg.sigma_bearing_deg))
    assert np.all(a.range <= cfg.max_range + 5 * cfg.sigma_range)
    # p_detect = 1 and no noise: exactly the visible objects, at their true range
    e = exact_detections(catalog, TRUE)
    vis = det.visible(TRUE)
    r, _ = range_bearing(TRUE[None], catalog.xy[vis])
    np.testing.assert_allclose(np.sort(e.range), np.sort(r[0]))
    np.testing.assert_array_equal(np.sort(e.cls), np.sort(catalog.cls[vis]))


def test_detector_confusion_rate():
    cat = Catalog(np.full(1, CLASS_INDEX["tank"]), np.array([[0.0, -5.0]]), np.zeros(1), np.ones(1), np.zeros(1))
    det = ObjectDetector(cat, DetectorConfig(p_detect=1.0, p_correct_class=0.7, clutter_rate=0))
    rng = np.random.default_rng(0)
    cls = np.concatenate([det.detect(np.zeros(3), rng).cls for _ in range(3000)])
    assert cls.size == 3000
    assert abs(np.mean(cls == CLASS_INDEX["tank"]) - 0.7) < 0.03
    assert len(set(cls.tolist())) == len(CLASSES)  # errors go to every other class


def test_detector_occlusion():
    # a pillar 10 m ahead behind a box 5 m ahead: hidden only with occlusion on
    cat = Catalog(np.array([CLASS_INDEX["pillar"], CLASS_INDEX["box"]]), np.array([[0.0, -10.0], [0.0, -5.0]]),
                  np.zeros(2), np.array([0.5, 2.0]), np.array([0.0, 2.0]))
    pose = np.zeros(3)
    assert ObjectDetector(cat, DetectorConfig()).visible(pose).tolist() == [True, True]
    assert ObjectDetector(cat, DetectorConfig(occlusion=True)).visible(pose).tolist() == [False, True]


def test_confusion_matrix_rows_sum_to_one():
    c = confusion_matrix(5, 0.8)
    np.testing.assert_allclose(c.sum(1), 1)
    assert np.all(np.diag(c) == 0.8)


def poses_around(true, offsets_xy=(), offsets_yaw=()):
    p = [true + np.array([dx, dy, 0.0]) for dx, dy in offsets_xy] + [true + np.array([0, 0, dw]) for dw in offsets_yaw]
    return np.asarray(p)


def test_object_likelihood_peaks_at_true_pose_and_falls_off(catalog):
    model = ObjectSensorModel(catalog, ObjectLikelihoodConfig())
    det = exact_detections(catalog, TRUE)
    assert len(det) >= 3
    steps = [0.0, 0.1, 0.3, 0.6, 1.2]
    for direction in ([1, 0], [0, 1], [-0.7, 0.7]):
        ll = model.log_likelihood(poses_around(TRUE, [(s * direction[0], s * direction[1]) for s in steps]), det)
        assert np.argmax(ll) == 0
        assert np.all(np.diff(ll) < 0), ll
    ll = model.log_likelihood(poses_around(TRUE, offsets_yaw=np.radians([0, 1, 3, 6, -1, -3, -6])), det)
    assert np.argmax(ll) == 0 and np.all(np.diff(ll[:4]) < 0) and np.all(np.diff(ll[[0, 4, 5, 6]]) < 0)
    # a random pose far away is much less likely
    far = np.array([[5.0, 45.0, -2.0]])
    assert model.log_likelihood(far, det)[0] < ll[0] - 10


def test_wrong_class_lowers_the_likelihood(catalog):
    model = ObjectSensorModel(catalog, ObjectLikelihoodConfig(p_correct_class=0.85))
    det = exact_detections(catalog, TRUE)
    wrong = Detections(det.cls.copy(), det.range, det.bearing)
    wrong.cls[0] = (wrong.cls[0] + 1) % len(CLASSES)
    l_right, l_wrong = model.log_likelihood(TRUE[None], det)[0], model.log_likelihood(TRUE[None], wrong)[0]
    assert l_wrong < l_right - 1.0
    # with a perfect classifier the wrong class cannot be matched at all: it becomes clutter
    strict = ObjectSensorModel(catalog, ObjectLikelihoodConfig(p_correct_class=1.0))
    assert strict.log_likelihood(TRUE[None], wrong)[0] < l_wrong


def test_unseen_object_is_penalized(catalog):
    model = ObjectSensorModel(catalog, ObjectLikelihoodConfig())
    det = exact_detections(catalog, TRUE)
    fewer = Detections(det.cls[1:], det.range[1:], det.bearing[1:])
    # dropping an exact detection swaps its matched term for the object's miss penalty, exactly
    r, b = range_bearing(TRUE[None], catalog.xy)
    j = int(np.argmin(np.abs(r[0] - det.range[0]) + np.abs(b[0] - det.bearing[0])))
    log_v, log_miss = model.log_visibility(r[0, j], b[0, j])
    c = model.cfg
    matched = float(model.log_confusion[catalog.cls[j], det.cls[0]] + log_v
                    - math.log(c.sigma_range * math.radians(c.sigma_bearing_deg) * 2 * math.pi))
    drop = model.log_likelihood(TRUE[None], det)[0] - model.log_likelihood(TRUE[None], fewer)[0]
    assert drop == pytest.approx(matched - float(log_miss), rel=1e-9)
    assert float(log_miss) < -1.0  # the penalty is real: p_detect 0.9 inside the window
    # no detection at all where objects are expected < no detection where nothing is expected
    none = Detections(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    empty_view = np.array([[25.0, 1.0, 0.0]])  # at the top border, looking out of the arena
    assert model.log_likelihood(TRUE[None], none)[0] < model.log_likelihood(empty_view, none)[0]


def test_one_object_explains_one_detection(catalog):
    """Two identical detections of one object: one is matched, the other is clutter (not two matches)."""
    one = Catalog(np.full(1, CLASS_INDEX["tank"]), np.array([[0.0, -5.0]]), np.zeros(1), np.ones(1), np.zeros(1))
    model = ObjectSensorModel(one, ObjectLikelihoodConfig())
    pose = np.zeros((1, 3))  # yaw 0 faces map up (-y): the tank is 5 m dead ahead
    d1 = Detections(np.full(1, CLASS_INDEX["tank"]), np.array([5.0]), np.array([0.0]))
    d2 = Detections(np.full(2, CLASS_INDEX["tank"]), np.array([5.0, 5.0]), np.array([0.0, 0.0]))
    l1, l2 = model.log_likelihood(pose, d1)[0], model.log_likelihood(pose, d2)[0]
    assert l2 == pytest.approx(l1 + model.log_clutter, rel=1e-12)
    assert l1 > 0 > l2  # a match is worth more than the density of clutter; a duplicate is not a match


def test_clutter_density_counts_the_class_and_all_round_view_has_no_edge(catalog):
    c = ObjectLikelihoodConfig()
    model = ObjectSensorModel(catalog, c)
    window = (c.max_range - c.min_range) * math.radians(c.fov_deg)
    assert model.log_clutter == pytest.approx(math.log(c.clutter_rate / (window * len(CLASSES))))
    full = ObjectSensorModel(catalog, ObjectLikelihoodConfig(fov_deg=360))
    lv_behind, _ = full.log_visibility(np.array(5.0), np.array(math.pi))
    lv_ahead, _ = full.log_visibility(np.array(5.0), np.array(0.0))
    assert float(lv_behind) == pytest.approx(float(lv_ahead)) == pytest.approx(math.log(c.p_detect), abs=1e-6)


def _object_ll_loop(model, catalog, states, det):
    """Plain per-particle, per-detection, per-object reference of ObjectSensorModel."""
    c = model.cfg
    lc = model.log_confusion
    sb = math.radians(c.sigma_bearing_deg)
    out = []
    for x in states:
        r, b = range_bearing(x[None], catalog.xy)
        r, b = r[0], b[0]
        log_v, log_miss = model.log_visibility(r, b)
        pairs = []  # (score, k, j) of every gated pair that beats clutter
        for k in range(len(det)):
            for j in range(len(catalog)):
                dr = det.range[k] - r[j]
                db = (det.bearing[k] - b[j] + np.pi) % (2 * np.pi) - np.pi
                if abs(dr) > c.gate_sigma * c.sigma_range or abs(db) > c.gate_sigma * sb:
                    continue
                v = (lc[catalog.cls[j], det.cls[k]] + log_v[j] - 0.5 * (dr / c.sigma_range) ** 2 - 0.5 * (db / sb) ** 2
                     - math.log(c.sigma_range * sb * 2 * math.pi))
                gain = v - log_miss[j]  # the match replaces the detection's clutter and the object's miss
                if gain > model.log_clutter:
                    pairs.append((gain, k, j, v))
        assoc, used = set(), set()
        total = len(det) * model.log_clutter
        for gain, k, j, v in sorted(pairs, reverse=True):  # greedy one-to-one: best gain first
            if k not in used and j not in assoc:
                used.add(k)
                assoc.add(j)
                total += v - model.log_clutter
        total += sum(log_miss[j] for j in range(len(catalog)) if j not in assoc)
        out.append(total / c.temperature)
    return np.array(out)


def test_object_likelihood_vectorized_equals_loop(catalog):
    rng = np.random.default_rng(2)
    det = ObjectDetector(catalog, DetectorConfig(clutter_rate=1.0)).detect(TRUE, rng)
    states = TRUE + np.c_[rng.normal(0, 0.5, (25, 2)), rng.normal(0, 0.05, 25)]
    states[:3] = [[5, 5, 0], [45, 45, 3], [25, 2, -1]]  # far away and edge cases
    model = ObjectSensorModel(catalog, ObjectLikelihoodConfig(temperature=1.3))
    np.testing.assert_allclose(model.log_likelihood(states, det), _object_ll_loop(model, catalog, states, det), rtol=1e-10, atol=1e-9)


def test_object_likelihood_culling_a_compact_cloud_stays_close_to_the_loop(catalog):
    """A compact cloud keeps only the objects near it (the case above keeps the whole arena): the
    objects it drops, beyond max_range + 4 soft_range of every particle, change the log-likelihood by
    their small missed terms only (an approximation, documented in the module)."""
    rng = np.random.default_rng(2)
    det = ObjectDetector(catalog, DetectorConfig(clutter_rate=1.0)).detect(TRUE, rng)
    states = TRUE + np.c_[rng.normal(0, 0.5, (25, 2)), rng.normal(0, 0.05, 25)]
    model = ObjectSensorModel(catalog, ObjectLikelihoodConfig(temperature=1.3))
    assert 0 < model.nearby(states).size < len(catalog)  # the culling path
    np.testing.assert_allclose(model.log_likelihood(states, det), _object_ll_loop(model, catalog, states, det), rtol=0, atol=1e-2)


def test_object_likelihood_associates_a_pair_worth_more_than_clutter_plus_a_miss():
    """A detection whose match scores below clutter alone but above clutter plus the object's missed
    term is associated: leaving it as clutter also charges the object as missed (review finding)."""
    from localize.auv.detector import Detections
    from localize.auv.world import CLASS_INDEX
    from localize.auv.sensors import _log_normal

    cat = Catalog(np.array([CLASS_INDEX["pillar"]]), np.array([[10.0, 5.0]]), np.zeros(1), np.ones(1), np.zeros(1))
    m = ObjectSensorModel(cat, ObjectLikelihoodConfig(temperature=1.0))
    c = m.cfg
    st = np.array([[10.0, 10.0, 0.0]])
    dr, db = 3.5 * c.sigma_range, 2.5 * m.sigma_b  # a pillar seen as a tank, off in range and bearing
    det = Detections(np.array([CLASS_INDEX["tank"]]), np.array([5.0 + dr]), np.array([db]))
    r, b = range_bearing(st, cat.xy)
    log_v, log_miss = m.log_visibility(r, b)
    match = float(m.log_confusion[CLASS_INDEX["pillar"], CLASS_INDEX["tank"]] + _log_normal(np.array(dr), c.sigma_range)
                  + _log_normal(np.array(db), m.sigma_b) + log_v[0, 0])
    assert m.log_clutter + log_miss[0, 0] < match < m.log_clutter  # the case in question
    assert m.log_likelihood(st, det)[0] == pytest.approx(match)


def test_object_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="objects.p_detect"):
        ObjectSensorModel(Catalog(np.zeros(1, np.int64), np.zeros((1, 2)), np.zeros(1), np.ones(1), np.zeros(1)),
                          ObjectLikelihoodConfig(p_detect=1.0))
    with pytest.raises(ConfigError, match="scan.w_hit"):
        ScanLikelihoodConfig(w_hit=0.5).validate()


# ------------------------------------------------------------------ geometric baseline
def test_scanner_beams_and_noise_free_scan(catalog):
    sc = RangeScanner(catalog.primitives(), ScannerConfig(n_beams=36, fov_deg=360, sigma_range=0, p_random=0, p_dropout=0))
    assert sc.angles.size == 36 and np.allclose(np.diff(sc.angles), 2 * np.pi / 36)
    z = sc.scan(TRUE, np.random.default_rng(0))
    np.testing.assert_array_equal(z, sc.expected(TRUE[None])[0])
    assert (z < sc.cfg.max_range).any()


def _scan_ll_loop(model, states, z):
    c, rmax = model.cfg, model.scanner.cfg.max_range
    exp = model.scanner.expected(states)  # all primitives, no culling
    out = np.zeros(len(states))
    for i in range(len(states)):
        for m in range(z.size):
            g = math.exp(-0.5 * ((z[m] - exp[i, m]) / c.sigma_range) ** 2) / (c.sigma_range * math.sqrt(2 * math.pi))
            out[i] += math.log(c.w_hit * g + c.w_random / rmax + c.w_max * (z[m] >= rmax - c.max_tolerance))
    return out / c.temperature


def test_scan_likelihood_vectorized_equals_loop_and_peaks(catalog):
    sc = RangeScanner(catalog.primitives(), ScannerConfig(n_beams=24))
    model = ScanSensorModel(sc, ScanLikelihoodConfig())
    rng = np.random.default_rng(4)
    z = sc.scan(TRUE, rng)
    states = TRUE + np.c_[rng.normal(0, 0.5, (15, 2)), rng.normal(0, 0.05, 15)]
    np.testing.assert_allclose(model.log_likelihood(states, z), _scan_ll_loop(model, states, z), rtol=1e-10)
    clean = RangeScanner(sc.prims, ScannerConfig(n_beams=24, sigma_range=0, p_random=0, p_dropout=0)).scan(TRUE, rng)
    steps = [0.0, 0.1, 0.3, 0.6]
    ll = model.log_likelihood(poses_around(TRUE, [(s, 0.0) for s in steps]), clean)
    assert np.argmax(ll) == 0 and np.all(np.diff(ll) < 0)


def test_occlusion_off_axis():
    from localize.auv.detector import DetectorConfig, ObjectDetector
    from localize.auv.world import CLASS_INDEX, Catalog
    cat = Catalog(np.array([CLASS_INDEX["pillar"], CLASS_INDEX["box"]]), np.array([[6.0, -8.0], [3.0, -4.0]]),
                  np.zeros(2), np.array([0.5, 2.0]), np.array([0.0, 2.0]))  # both at bearing +36.9 deg
    assert ObjectDetector(cat, DetectorConfig(occlusion=True)).visible(np.zeros(3)).tolist() == [False, True]
