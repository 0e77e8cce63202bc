"""SWA-PF: distance maps, observations, the likelihood, kernels, initialization and whole flights."""

import json
import re

from pathlib import Path

import numpy as np
import pytest

from localize.formats import Camera, SemanticMap, Telemetry, Trajectory, write_camera, write_gt, write_label_frame, write_map, write_telemetry
from localize.metrics import compute_metrics
from localize.particles import ParticleSet
from localize.schema import ConfigError, from_dict
from localize.swapf import DistanceMap, ObservationConfig, SemanticSensorConfig, SemanticSensorModel, make_observation
from localize.swapf.config import LocalizeConfig
from localize.swapf.descriptor import RingIndex
from localize.swapf.distance_map import OFF_MAP
from localize.swapf.kernels import CostCurve, cost_numba, cost_numpy, plane_words
from localize.swapf.localizer import Localizer, localize_flight
from localize.taxonomy import DEFAULT_UAV_TO_MAP, UAV_CLASSES, WORLD_CLASSES, MappingError, mapping_lut
from scene import block_map, render, straight_flight, write_confusion

CAM = Camera(160, 160, 60.0)


@pytest.fixture(scope="module")
def smap():
    return block_map(500, 700, seed=3, n_blocks=500)


def test_distance_map_exact_capped_padded():
    lab = np.zeros((50, 60), np.uint8)
    lab[10, 20] = 1
    m = SemanticMap(lab, 1.0, ("a", "b", "c"))
    d = DistanceMap.fit(m, cap_px=30, pad_px=5)
    assert d.dist.shape == (3, 60, 72) and d.shape == (50, 60) and d.slack == 2  # rows: whole 32-bit words
    assert (d.dist[:, :, -7:] == OFF_MAP).all()
    inner = d.dist[1, 5:-5, 5:65]
    assert inner[10, 20] == 0 and inner[10, 27] == 7 and inner[13, 24] == 5  # 3-4-5 triangle
    assert inner[49, 59] == 30  # capped
    assert (d.dist[:, :5] == OFF_MAP).all() and (d.dist[2, 5:-5, 5:65] == 30).all()  # absent class: cap
    assert d.present.tolist() == [True, True, False]
    assert d.lookup(1, np.array([20.5, -100.0]), np.array([10.5, 5.0])).tolist() == [0, OFF_MAP]


def test_the_published_bowl_weighs_the_edges_as_the_published_code(smap):
    """center_field: bowl is the published code's matrix: 1 + the distance from the centre in pixels of
    a 400 x 400 frame, capped at 256; ours weighs the centre most. The paper configs use the bowl."""
    from localize.schema import load_config
    from localize.swapf.observation import center_weights

    cam = Camera(200, 100, 60.0)
    u = np.array([0.0, 50.0, 0.0, 100.0])
    v = np.array([0.0, 0.0, 25.0, 50.0])  # the centre, halfway to the right and to the top edge, a corner
    bowl = center_weights(u, v, cam, ObservationConfig(center_field="bowl"))
    np.testing.assert_allclose(bowl, [1.0, 101.0, 101.0, 256.0])  # 400/200 x 50 = 100 px; corner 283 px: capped
    ours = center_weights(u, v, cam, ObservationConfig())
    assert ours[0] == 1.0 and ours[3] == pytest.approx(0.5) and np.all(np.diff(ours[[0, 1, 3]]) < 0)
    with pytest.raises(ConfigError, match=r"observation.center_field: got 'ring', expected one of \['center', 'bowl'\]"):
        ObservationConfig(center_field="ring").validate()
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    lab = render(smap, CAM, (350.0, 250.0, 150.0, 0.3))
    o = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(n_samples=256, stratify_power=0.0,
                                                                           center_field="bowl"), np.random.default_rng(0))
    r = np.hypot(o.u, o.v)
    assert o.w[np.argmax(r)] > 20 * o.w[np.argmin(r)] and np.isclose(o.w.sum(), 1.0)
    root = Path(__file__).resolve().parents[1] / "configs" / "localize"
    for name in ("paper_fixed-alt.yaml", "paper_variable-alt.yaml"):
        cfg = load_config(LocalizeConfig, root / name)
        assert cfg.observation.center_field == "bowl" and cfg.filter.resampler == "multinomial", name


def test_observation_sampling(smap):
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    lab = render(smap, CAM, (350.0, 250.0, 150.0, 0.3))
    rng = np.random.default_rng(0)
    obs = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(n_samples=256), rng)
    assert obs.k == 256 and np.isclose(obs.w.sum(), 1.0)
    counts = np.bincount(obs.cls, minlength=len(smap.classes))
    present = obs.class_fraction > 0
    # stratified: classes share the samples evenly unless they have fewer pixels
    assert counts[present].min() >= min(256 // present.sum(), int((obs.class_fraction[present] * lab.size).min()))
    # stratify_power 1: each class weighs its pixel share (unbiased), whatever its sample share
    cfg1 = ObservationConfig(n_samples=256, stratify_power=1.0, center_edge_weight=1.0)
    o1 = make_observation(lab, lut, len(smap.classes), CAM, cfg1, rng)
    per_class = np.bincount(o1.cls, weights=o1.w, minlength=len(smap.classes))
    assert np.allclose(per_class, o1.class_fraction, atol=1e-6)
    # the default stratify_power 0.5: each class weighs the geometric mean of its pixel and sample shares
    cfgh = ObservationConfig(n_samples=256, stratify_power=0.5, center_edge_weight=1.0)
    oh = make_observation(lab, lut, len(smap.classes), CAM, cfgh, rng)
    share = np.bincount(oh.cls, minlength=len(smap.classes)) / oh.k
    want = np.sqrt(oh.class_fraction * share)
    np.testing.assert_allclose(np.bincount(oh.cls, weights=oh.w, minlength=len(smap.classes)), want / want.sum(), atol=1e-6)
    # centre field (classes weighted equally): the centre weighs more than the corners
    o0 = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(n_samples=256, stratify_power=0.0), rng)
    r = np.hypot(o0.u, o0.v)
    assert o0.w[np.argmin(r)] > o0.w[np.argmax(r)]
    # all unknown -> no observation (predict-only step)
    assert make_observation(np.full_like(lab, 255), lut, len(smap.classes), CAM, ObservationConfig(), rng) is None


def _sensor(smap, **kw):
    cfg = SemanticSensorConfig(**kw)
    d = DistanceMap.fit(smap, cfg.distance_cap_px, pad_px=100, with_labels=cfg.reverse_weight > 0)
    return SemanticSensorModel(d, CAM, cfg)


@pytest.mark.parametrize("likelihood", ["gaussian", "published"])
def test_likelihood_peaks_at_true_pose(smap, likelihood):
    truth = np.array([350.0, 250.0, 150.0, 0.7])
    lab = render(smap, CAM, truth)
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    obs = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(n_samples=1024), np.random.default_rng(0))
    sensor = _sensor(smap, likelihood=likelihood, sigma_m=3.0, sigma_max_m=3.0)
    for dim, offsets in [(0, np.arange(-20, 21, 2.0)), (1, np.arange(-20, 21, 2.0)), (3, np.radians(np.arange(-30, 31, 3.0))),
                         (2, np.arange(-60, 61, 10.0))]:
        poses = np.tile(truth, (offsets.size, 1))
        poses[:, dim] += offsets
        ll = sensor.log_likelihood(poses, obs)
        assert offsets[np.argmax(ll)] == 0, (dim, ll)
        assert ll[0] < ll.max() and ll[-1] < ll.max()
    # the formulas themselves (any monotone transform would pass the peak test): gaussian -T e; published
    # -2 log(E + eps) with E = k e, the summed weighted pixel distances
    e = sensor.cost(poses, obs)
    ll = sensor.log_likelihood(poses, obs)
    if likelihood == "gaussian":
        np.testing.assert_allclose(ll, -sensor.cfg.temperature * e, rtol=1e-12)
    else:
        np.testing.assert_allclose(ll, -2.0 * np.log(e * obs.k + sensor.cfg.published_eps), rtol=1e-12)
        assert np.isclose(sensor.log_likelihood(truth[None], obs)[0], -2.0 * np.log(sensor.cfg.published_eps), atol=1e-6)


def test_cost_curves_are_the_documented_per_sample_costs(smap):
    d = np.arange(256, dtype=np.uint8)
    g = _sensor(smap, sigma_m=4.0, sigma_max_m=30.0, floor=3.0)
    mpp = g.dmap.meters_per_pixel
    for spread, sigma in ((None, 30.0), (8.0, 8.0), (1.0, 4.0)):  # coarse to fine: sigma follows the cloud
        assert g.adapt(spread) == sigma
        want = np.minimum((d * mpp) ** 2 / (2 * sigma**2), 3.0)
        want[OFF_MAP] = 3.0  # off the map costs the floor by default
        assert np.allclose(g.curve(d), want, rtol=1e-6)
    p = _sensor(smap, likelihood="published", out_of_map_cost=50.0)
    want = d.astype(float)
    want[OFF_MAP] = 50.0
    assert np.array_equal(p.curve(d[: p.dmap.cap + 1]), want[: p.dmap.cap + 1]) and p.curve(np.uint8(OFF_MAP)) == 50.0


def test_off_the_map_costs_no_more_than_the_worst_miss_on_it(smap):
    """On a 0.5 m/px map the 100 px cap is 50 m: with a broad sigma (30 m) no sample on the map reaches the
    floor, so the default off-map cost is the cost at the cap; a true pose near the edge then does not rank
    below poses on the map whose every sample misses. Once sigma is small, the floor again."""
    from localize.swapf.distance_map import OFF_MAP
    from localize.swapf.search import SearchConfig, TrackSearch

    fine = SemanticMap(smap.labels, 0.5, smap.classes)
    g = _sensor(fine, sigma_m=4.0, sigma_max_m=30.0, floor=4.0)
    cap = np.uint8(g.dmap.cap)
    at_cap = float(g.curve(cap))
    assert at_cap == pytest.approx((50.0**2) / (2 * 30.0**2), rel=1e-6) and at_cap < 4.0
    assert float(g.curve(np.uint8(OFF_MAP))) == pytest.approx(at_cap)
    g.adapt(1.0)  # sigma 4 m: the cap costs far more than the floor
    assert float(g.curve(np.uint8(OFF_MAP))) == 4.0 == float(g.curve(cap))
    assert float(_sensor(fine, out_of_map_cost=9.0).curve(np.uint8(OFF_MAP))) == 9.0  # an explicit cost stands
    ts = TrackSearch(g.dmap, g.gsd_per_alt, 4.0, None, 40.0, SearchConfig(enabled=True, sigma_m=30.0))
    assert ts.oom == pytest.approx(at_cap)


@pytest.mark.parametrize("loop", ["gather", "split"])
def test_numba_and_numpy_agree(smap, loop):
    """Both forms of the numba sample loop (this CPU uses ``kernels.SAMPLE_LOOP``) against numpy."""
    from functools import partial

    from localize.swapf import kernels

    cost_numba = partial(kernels.cost_numba, loop=loop)

    assert kernels.HAVE_NUMBA  # else cost_numba falls back to cost_numpy and this would compare it with itself
    sensor = _sensor(smap)
    lab = render(smap, CAM, (300.0, 200.0, 200.0, -1.0))
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    obs = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(), np.random.default_rng(1))
    rng = np.random.default_rng(2)
    n = 3000
    # spread over and beyond the map edges so both the fast and the bounds-checked paths run
    st = np.column_stack([rng.uniform(-200, 900, n), rng.uniform(-200, 700, n), rng.uniform(100, 600, n), rng.uniform(-np.pi, np.pi, n)])
    args = (obs.u, obs.v, obs.cls, obs.w, sensor.dmap.dist, sensor.curve, sensor.gsd_per_alt, sensor.inv_mpp, sensor.dmap.pad)
    # the default curve charges the floor off the map: an off-map cost of its own as well, or a kernel that
    # charges the floor there would pass (review finding)
    assert sensor.curve.oom == sensor.curve.floor
    for curve in (sensor.curve, CostCurve(sensor.curve.q, 0.0, sensor.curve.floor, 9.0)):
        c_args = args[:5] + (curve,) + args[6:]
        a = cost_numba(st, *c_args)
        b = cost_numpy(st, *c_args)
        close = np.abs(a - b) <= 1e-5 * np.maximum(1, np.abs(b))
        # fastmath may fuse multiply-adds: a sample on a pixel boundary can land on the neighbour pixel
        assert close.mean() > 0.98
        assert np.abs(a - b).max() <= 3 * max(curve.floor, curve.oom) * obs.w.max()
    for bins in (0, 100):
        assert np.allclose(cost_numba(st[:50], *args, yaw_bins=bins), cost_numpy(st[:50], *args, yaw_bins=bins), atol=0.05)
    # planes whose rows are not whole 32-bit words (not from DistanceMap.fit): the kernel widens them
    odd = sensor.dmap.dist[:, :, :-3]
    assert odd.shape[2] % 4 and plane_words(odd).shape[2] * 4 == odd.shape[2] + 3
    odd_args = args[:4] + (odd,) + args[5:]
    a, b = cost_numba(st, *odd_args), cost_numpy(st, *odd_args)
    assert (np.abs(a - b) <= 1e-5 * np.maximum(1, np.abs(b))).mean() > 0.98


def test_numba_sample_loops_agree_and_the_host_choice_is_one_of_them(smap, monkeypatch):
    from localize.swapf import kernels

    llvm = pytest.importorskip("llvmlite.binding")
    # the rule: gathers on AVX-512 CPUs, the split loop elsewhere (it ran 2.2x faster on AVX2 cores)
    for features, want in (({"avx512f": True, "avx2": True}, True), ({"avx2": True}, False)):
        monkeypatch.setattr(llvm, "get_host_cpu_features", lambda f=features: f)
        assert kernels._host_gathers() is want
    monkeypatch.undo()
    assert kernels.SAMPLE_LOOP == ("gather" if kernels._host_gathers() else "split")
    sensor = _sensor(smap)
    lab = render(smap, CAM, (300.0, 200.0, 200.0, -1.0))
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    obs = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(), np.random.default_rng(1))
    rng = np.random.default_rng(3)
    st = np.column_stack([rng.uniform(0, 700, 500), rng.uniform(0, 500, 500), rng.uniform(100, 300, 500), rng.uniform(-np.pi, np.pi, 500)])
    args = (obs.u, obs.v, obs.cls, obs.w, sensor.dmap.dist, sensor.curve, sensor.gsd_per_alt, sensor.inv_mpp, sensor.dmap.pad)
    g, s = cost_numba(st, *args, loop="gather"), cost_numba(st, *args, loop="split")
    # the same samples summed in another order; fastmath may move a sample on a pixel boundary
    assert (np.abs(g - s) <= 1e-5 * np.maximum(1, np.abs(s))).mean() > 0.98
    assert np.array_equal(cost_numba(st, *args), g if kernels.SAMPLE_LOOP == "gather" else s)
    with pytest.raises(ValueError, match="loop: got 'fast', expected 'gather' or 'split'"):
        cost_numba(st, *args, loop="fast")


def _reverse_obs(smap, truth):
    lab = render(smap, CAM, truth)
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    reverse = np.zeros(len(smap.classes), bool)
    reverse[np.unique(lut[lut != 255])] = True
    return make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(), np.random.default_rng(1),
                            smap.classes, reverse)


def test_reverse_term_kernels_agree_and_charge_what_the_frame_lacks(smap):
    """The reverse (map -> frame) term: numba and numpy give the same costs (fast and bounds-checked
    paths), it is zero where frame and map agree, and a frame without some map class costs the
    poses whose footprint holds that class."""
    from localize.swapf.kernels import Reverse

    truth = np.array([300.0, 200.0, 200.0, -1.0])
    obs = _reverse_obs(smap, truth)
    sensor = _sensor(smap, reverse_weight=2.0)
    assert sensor.uses_reverse and obs.rev2.shape == (obs.k, len(smap.classes))
    # a sample's own class is at distance 0 in the frame
    assert np.all(obs.rev2[np.arange(obs.k), obs.cls] == 0)
    rng = np.random.default_rng(2)
    n = 3000
    st = np.column_stack([rng.uniform(-200, 900, n), rng.uniform(-200, 700, n), rng.uniform(100, 600, n), rng.uniform(-np.pi, np.pi, n)])
    args = (obs.u, obs.v, obs.cls, obs.w, sensor.dmap.dist, sensor.curve, sensor.gsd_per_alt, sensor.inv_mpp, sensor.dmap.pad)
    rev = Reverse(sensor.dmap.labels, obs.rev2, 1 / (2 * sensor.sigma**2), sensor.cfg.floor, 2.0)
    a, b = cost_numba(st, *args, rev=rev), cost_numpy(st, *args, rev=rev)
    assert (np.abs(a - b) <= 1e-5 * np.maximum(1, np.abs(b))).mean() > 0.98
    fwd = cost_numpy(st, *args)
    assert np.all(b >= fwd - 1e-6) and (b > fwd + 1e-3).mean() > 0.5  # it adds cost away from the truth
    # fully off the map: both terms charge the out-of-map cost
    far = np.array([[-5000.0, -5000.0, 200.0, 0.0]])
    assert cost_numpy(far, *args, rev=rev)[0] == pytest.approx(3 * sensor.curve.oom, rel=1e-5)
    # at the truth the frame shows what the map shows: the reverse term adds (almost) nothing
    assert sensor.cost(truth[None], obs)[0] == pytest.approx(cost_numpy(truth[None], *args)[0], abs=0.02)
    # a frame that lost every building (relabelled ground): the truth now pays for the map's buildings
    lab = render(smap, CAM, truth)
    lab[np.isin(lab, [UAV_CLASSES.index("roof"), UAV_CLASSES.index("wall")])] = UAV_CLASSES.index("ground")
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    rv = np.zeros(len(smap.classes), bool)
    rv[np.unique(lut[lut != 255])] = True
    o2 = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(), np.random.default_rng(1), smap.classes, rv)
    b_id = smap.classes.index("building")
    assert np.all(o2.rev2[:, b_id] >= 1e8)  # absent from the frame: REVERSE_ABSENT_PX^2
    assert sensor.cost(truth[None], o2)[0] > _sensor(smap).cost(truth[None], o2)[0] + 0.05


def test_reverse_term_keeps_the_likelihood_peak_at_the_truth(smap):
    truth = np.array([350.0, 250.0, 150.0, 0.7])
    obs = _reverse_obs(smap, truth)
    sensor = _sensor(smap, sigma_m=3.0, sigma_max_m=3.0, reverse_weight=1.0)
    for dim, offsets in [(0, np.arange(-20, 21, 2.0)), (1, np.arange(-20, 21, 2.0)), (3, np.radians(np.arange(-30, 31, 3.0)))]:
        poses = np.tile(truth, (offsets.size, 1))
        poses[:, dim] += offsets
        ll = sensor.log_likelihood(poses, obs)
        assert offsets[np.argmax(ll)] == 0, (dim, ll)
    with pytest.raises(ConfigError, match="reverse_weight: the reverse term belongs to the gaussian likelihood"):
        SemanticSensorConfig(likelihood="published", reverse_weight=1.0).validate()
    with pytest.raises(ConfigError, match=r"reverse_weight: got -1.0, expected >= 0"):
        SemanticSensorConfig(reverse_weight=-1.0).validate()


def test_yaw_bins_quantize(smap):
    lab = render(smap, CAM, (350.0, 250.0, 150.0, 0.0))
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    obs = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(), np.random.default_rng(0))
    s = _sensor(smap, yaw_bins=100)
    step = 2 * np.pi / 100
    p = np.array([[350.0, 250.0, 150.0, 0.3 * step], [350.0, 250.0, 150.0, 0.0]])
    c = s.cost(p, obs)
    assert c[0] == c[1]  # same bin -> same cost
    exact = _sensor(smap, yaw_bins=0).cost(p, obs)
    assert exact[0] != exact[1]  # without bins the 1.1 deg apart poses do differ: the bins did the quantizing
    far = s.cost(np.array([[350.0, 250.0, 150.0, 0.0], [350.0, 250.0, 150.0, 10 * step]]), obs)
    assert far[1] > far[0]  # a different bin is a different (here worse) yaw


def test_ring_descriptor_is_rotation_invariant(smap):
    idx = RingIndex.fit(smap, grid_m=4.0, ring_edges_m=(0, 10, 25, 45))
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    f = [idx.frame_descriptor(lut[render(smap, CAM, (350.0, 250.0, 150.0, y))], CAM, 150.0)[0] for y in (0.0, 1.3, -2.5)]
    assert np.abs(f[0] - f[1]).max() < 0.08 and np.abs(f[0] - f[2]).max() < 0.08
    frac, usable = idx.frame_descriptor(lut[render(smap, CAM, (350.0, 250.0, 150.0, 1.0))], CAM, 150.0)
    score = idx.score(frac, usable)
    r, c = int(250 / 4), int(350 / 4)
    assert score[r, c] <= np.quantile(score, 0.01)  # the true cell is among the best 1 %


def test_ring_descriptor_matches_its_true_cell_with_many_unknown_pixels(smap):
    """A frame's unknown pixels (a class the map lacks, e.g. water; 255) counted in its rings' totals, so
    its class fractions shrank and missed the true cell (review finding: 40 % unknown at random put the
    true cell in the best 1 % in 2 of 25 trials). Both sides are fractions of their known pixels now."""
    from localize.taxonomy import IGNORE

    idx = RingIndex.fit(smap, grid_m=4.0, ring_edges_m=(0, 12, 30, 55, 85))
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(10):
        pose = (rng.uniform(150, 550), rng.uniform(150, 350), 150.0, rng.uniform(-np.pi, np.pi))
        lab = lut[render(smap, CAM, pose)]
        lab[rng.random(lab.shape) < 0.4] = IGNORE
        frac, usable = idx.frame_descriptor(lab, CAM, 150.0)
        score = idx.score(frac, usable)
        hits += score[int(pose[1] / idx.cell_m[1]), int(pose[0] / idx.cell_m[0])] <= np.quantile(score, 0.01)
    assert hits >= 9, hits


def test_ring_sampling_focuses_a_share_of_the_positions_on_the_very_best_cells():
    """init.focus: that share of the positions lies in the best focus_fraction of the top cells; all of
    them stay within the top cells."""
    idx = RingIndex(np.zeros((1, 1, 50, 80), np.float32), (0.0, 10.0), 4.0, (320.0, 200.0))
    score = np.random.default_rng(0).random((50, 80)).astype(np.float32)
    order = np.argsort(score, axis=None)
    top, best = set(order[:400].tolist()), set(order[:40].tolist())  # top 10 %, best tenth of those

    def cells(xy):
        return ((xy[:, 1] // 4).astype(int) * 80 + (xy[:, 0] // 4).astype(int)).tolist()

    plain = cells(idx.sample(4000, score, np.random.default_rng(1), 0.1))
    focused = cells(idx.sample(4000, score, np.random.default_rng(1), 0.1, focus=0.6, focus_fraction=0.1))
    assert set(plain) <= top and set(focused) <= top
    share = lambda c: np.mean([i in best for i in c])  # noqa: E731
    assert share(plain) == pytest.approx(0.1, abs=0.03)
    assert share(focused) == pytest.approx(0.6 + 0.4 * 0.1, abs=0.03)


def test_best_score_is_the_minimum_over_layers(smap):
    idx = RingIndex.fit(smap, grid_m=4.0, ring_edges_m=(0, 10, 25, 45))
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    lab = lut[render(smap, CAM, (350.0, 250.0, 150.0, 1.0))]
    descs = [idx.frame_descriptor(lab, CAM, a) for a in (80.0, 150.0, 300.0)]
    fr, us = np.stack([d[0] for d in descs]), np.stack([d[1] for d in descs])
    us[0] = False  # a layer without a usable ring scores inf
    cm = np.ones(len(smap.classes), bool)
    cm[-1] = False
    best, layer = idx.best_score(fr, us, cm)
    ref = np.stack([np.full(idx.desc.shape[2:], np.inf) if not u.any() else
                    sum(np.abs(idx.desc[r, c] - f[r, c]) for r in np.nonzero(u)[0] for c in np.nonzero(cm)[0]) / u.sum()
                    for f, u in zip(fr, us)])
    assert np.allclose(best, ref.min(0), rtol=1e-5, atol=1e-6)
    assert (layer == ref.argmin(0)).mean() > 0.999 and set(np.unique(layer)) <= {1, 2}
    assert np.allclose(idx.score(fr[1], us[1], cm), ref[1], rtol=1e-5, atol=1e-6)  # one layer


def _but_time(record) -> dict:
    """A diagnostics row without its wall time (step_ms), which no two runs share."""
    from dataclasses import asdict

    return {k: v for k, v in asdict(record).items() if k != "step_ms"}


def _flight(smap, n=25, alt=150.0, seed=0):
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.03, alt=alt)
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        lab = render(smap, CAM, gt.poses[i])
        flip = rng.random(lab.shape) < 0.05  # a little segmentation noise
        lab[flip] = rng.integers(0, 7, flip.sum())
        frames.append((i, lab))
    return gt, tel, frames


def _raw(**over):
    base = {"filter": {"n_particles": 3000}, "observation": {"n_samples": 512}}
    for k, v in over.items():
        base.setdefault(k, {}).update(v)
    return base


def _cfg(**over):
    return from_dict(LocalizeConfig, _raw(**over))


def test_converges_on_short_flight(smap):
    gt, tel, frames = _flight(smap)
    res = localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    m = compute_metrics(res.trajectory, gt, res.covariances)
    assert m["convergence_index"] is not None and m["convergence_index"] <= 10
    assert m["rmse_m"] < 5.0 and m["recall10"] == 1.0 and m["yaw_rmse_deg"] < 3.0
    assert res.records[0].particles == 3000


def test_the_compass_weighs_the_yaw_by_its_von_mises_likelihood(smap, tmp_path):
    """use_compass: the telemetry's yaw column is a measurement. Its likelihood is kappa (cos(yaw - h) - 1),
    kappa = 1 / sigma^2 (wrapped: a full turn off is no error), and a compass 20 deg off pulls the yaw
    estimate towards it while the same flight without it stays on the true yaw."""
    import math
    from dataclasses import replace

    from localize.compass import CompassSensorModel
    from localize.formats import read_telemetry, write_telemetry

    c = CompassSensorModel(5.0)
    states = np.zeros((4, 4))
    states[:, 3] = [0.3, 0.3 + 2 * math.pi, 0.3 + math.radians(5), 0.3 - math.radians(90)]
    ll = c.log_likelihood(states, 0.3)
    kappa = 1.0 / math.radians(5.0) ** 2
    np.testing.assert_allclose(ll, [0.0, 0.0, kappa * (math.cos(math.radians(5)) - 1), -kappa], atol=1e-9)
    gt, tel, frames = _flight(smap, n=12)
    off = math.radians(20.0)
    tel_c = replace(tel, yaw=gt.yaw + off)
    write_telemetry(tmp_path / "tel.csv", tel_c)  # the column survives a file
    np.testing.assert_allclose(read_telemetry(tmp_path / "tel.csv").yaw, tel_c.yaw, atol=1e-6)
    cfg = from_dict(LocalizeConfig, dict(_raw(), use_compass=True, compass_sigma_deg=2.0))

    def yaw_err(res):  # mean wrapped error over the last 6 frames, degrees
        d = np.angle(np.exp(1j * (res.trajectory.yaw[-6:] - gt.yaw[-6:])))
        return float(np.degrees(d.mean()))

    plain = yaw_err(localize_flight(smap, CAM, frames, tel, _cfg(), seed=0))
    pulled = yaw_err(localize_flight(smap, CAM, frames, tel_c, cfg, seed=0))
    assert abs(plain) < 2.0 and 8.0 < pulled < 20.0, (plain, pulled)  # between the truth and the compass: 13.7


def test_same_seed_same_trajectory(smap):
    gt, tel, frames = _flight(smap, n=8)
    a = localize_flight(smap, CAM, frames, tel, _cfg(), seed=5).trajectory.poses
    b = localize_flight(smap, CAM, frames, tel, _cfg(), seed=5).trajectory.poses
    c = localize_flight(smap, CAM, frames, tel, _cfg(), seed=6).trajectory.poses
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_the_consistency_term_widens_the_reported_covariance_only(smap):
    """convergence.consistency_frames changes the reported covariance (x, y variance + consistency_m^2, in
    std_xy too) and nothing else: the same poses, claims and diagnostics with it off."""
    gt, tel, frames = _flight(smap, n=14)
    on = localize_flight(smap, CAM, frames, tel, _cfg(), seed=3)
    off = localize_flight(smap, CAM, frames, tel, _cfg(convergence={"consistency_frames": 0}), seed=3)
    assert np.array_equal(on.trajectory.poses, off.trajectory.poses)
    assert np.array_equal(on.trajectory.converged, off.trajectory.converged) and on.trajectory.converged.any()
    extra = np.array([r.consistency_m for r in on.records]) ** 2
    assert all(r.consistency_m == 0.0 for r in off.records) and extra.max() > 0
    added = on.covariances - off.covariances
    np.testing.assert_allclose(added[:, 0, 0], extra, atol=1e-9)
    np.testing.assert_allclose(added[:, 1, 1], extra, atol=1e-9)
    added[:, 0, 0] = added[:, 1, 1] = 0.0
    assert np.abs(added).max() == 0.0
    np.testing.assert_allclose(on.trajectory.std_xy ** 2, off.trajectory.std_xy ** 2 + extra, rtol=1e-9)
    for a, b in zip(on.records, off.records):
        np.testing.assert_equal({k: v for k, v in _but_time(a).items() if k != "consistency_m"},
                                {k: v for k, v in _but_time(b).items() if k != "consistency_m"})  # (NaN == NaN here)


def test_the_consistency_term_covers_a_cloud_dragged_off_by_biased_frames(smap):
    """Frames seen from a pose dragged across the track (3 m a frame from frame 13, up to 15 m: a stretch of
    misread labels) pull a tight cloud off the truth. Without the term the 95 % ellipse loses the truth as
    the drag grows; with it, the estimate's moving against the odometry widens the ellipse over the drag.
    (A bias that then stays put fades out of the window after consistency_frames frames: the term sees
    movement against the odometry, not a constant offset.)"""
    n = 24
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.03, alt=150.0)
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        p = np.array(gt.poses[i], float)
        d = float(np.clip((i - 12) * 3.0, 0.0, 15.0))
        p[0] += d * np.cos(p[3])  # to the right of the heading (x right, y down, forward = (sin, -cos))
        p[1] += d * np.sin(p[3])
        lab = render(smap, CAM, p)
        flip = rng.random(lab.shape) < 0.05
        lab[flip] = rng.integers(0, 7, flip.sum())
        frames.append((i, lab))

    def inside(res):
        t = res.trajectory
        e = np.stack([t.x - gt.x, t.y - gt.y], 1)
        return np.array([float(v @ np.linalg.solve(c[:2, :2], v)) <= 5.991 for v, c in zip(e, res.covariances)])

    on = localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    off = localize_flight(smap, CAM, frames, tel, _cfg(convergence={"consistency_frames": 0}), seed=0)
    assert np.array_equal(on.trajectory.poses, off.trajectory.poses)
    err = np.hypot(on.trajectory.x - gt.x, on.trajectory.y - gt.y)
    drag = slice(13, 23)
    assert on.trajectory.converged[drag].all() and err[drag].max() > 10.0  # confidently dragged 10+ m off
    assert inside(on)[drag].all()
    assert inside(off)[drag].mean() <= 0.5


def test_label_frames_of_the_wrong_kind_are_clear_errors_and_odd_ids_a_warning(smap):
    """A float, RGB or int64 frame is an error naming what is expected; ids past the UAV classes (not 255)
    count as unknown, which the first frames report."""
    gt, tel, frames = _flight(smap, n=3)
    lab = frames[0][1]
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0))
    for bad in (lab.astype(float), np.stack([lab] * 3, axis=-1), lab.astype(np.int64)):
        with pytest.raises(ValueError, match=r"label frame: got ndarray .* expected an \(H, W\) uint8 array of UAV"):
            loc.observe(bad)
    odd = lab.copy()
    odd[: odd.shape[0] // 2] = 200
    with pytest.warns(UserWarning, match=r"pixel\(s\) hold ids \[200\] past the 7 UAV classes"):
        loc.observe(odd)


def test_telemetry_rows_without_a_label_frame_are_predict_only_steps(smap):
    """Every 3rd frame given: the rows between are predict-only steps (their motion kept), exactly as
    passing (frame, None) for them; every row gets a pose; frames out of order are an error."""
    gt, tel, frames = _flight(smap, n=12)
    some = [(f, lab) for f, lab in frames if f % 3 == 0]
    a = localize_flight(smap, CAM, some, tel, _cfg(), seed=2)
    b = localize_flight(smap, CAM, [(f, lab if f % 3 == 0 else None) for f, lab in frames], tel, _cfg(), seed=2)
    assert np.array_equal(a.trajectory.poses, b.trajectory.poses) and np.isfinite(a.trajectory.poses).all()
    assert [r.predict_only for r in a.records] == [f % 3 != 0 for f, _ in frames]
    with pytest.raises(ValueError, match=r"label frame 0 after frame 3: expected the frames in telemetry order"):
        localize_flight(smap, CAM, [frames[3], frames[0]], tel, _cfg(), seed=2)
    # the filter starts on the first frame given, not on the rows before it (they get no pose)
    late = localize_flight(smap, CAM, frames[4:], tel, _cfg(), seed=2)
    first = localize_flight(smap, CAM, [(f - 4, lab) for f, lab in frames[4:]],
                            type(tel)(tel.frame[4:] - 4, tel.t[4:], tel.vx[4:], tel.vy[4:], tel.yaw_rate[4:], tel.alt[4:]),
                            _cfg(), seed=2)
    assert np.isnan(late.trajectory.poses[:4]).all() and np.array_equal(late.trajectory.poses[4:], first.trajectory.poses)


@pytest.mark.parametrize("over", [{}, {"search": {"enabled": True}}], ids=["default", "search"])
def test_the_online_localizer_frame_by_frame_is_the_batch_run(smap, over):
    """A live loop (OnlineLocalizer.step per frame, each with its own telemetry row) gives exactly
    localize_flight's poses, flags and diagnostics; looking at the estimate between steps changes nothing."""
    from localize.swapf.localizer import OnlineLocalizer

    gt, tel, frames = _flight(smap, n=12)
    cfg = _cfg(**over)
    batch = localize_flight(smap, CAM, frames, tel, cfg, seed=4)
    online = OnlineLocalizer(smap, CAM, cfg, seed=4, has_alt=True)
    poses, flags, records = [], [], []
    for i, lab in frames:
        r = online.step(lab, tel.t[i], tel.vx[i], tel.vy[i], tel.yaw_rate[i], alt=tel.alt[i], frame=i)
        online.localizer.pf.estimate()  # a display's look at the cloud
        poses.append(r.pose)
        flags.append(r.converged)
        records.append(_but_time(r.record))
    assert np.array_equal(np.array(poses), batch.trajectory.poses)
    assert flags == batch.trajectory.converged.tolist() and any(flags)
    assert str(records) == str([_but_time(r) for r in batch.records])
    # live odometry: each frame with the motion since the previous one (motion=...), the same run
    live = OnlineLocalizer(smap, CAM, cfg, seed=4, has_alt=True)
    got = [live.step(lab, tel.t[i], alt=tel.alt[i], frame=i,
                     motion=None if i == 0 else (tel.vx[i - 1], tel.vy[i - 1], tel.yaw_rate[i - 1])).pose
           for i, lab in frames]
    assert np.array_equal(np.array(got), batch.trajectory.poses)


def test_the_online_localizer_refuses_inputs_it_cannot_use(smap):
    from localize.swapf.localizer import OnlineLocalizer

    gt, tel, frames = _flight(smap, n=3)
    online = OnlineLocalizer(smap, CAM, _cfg(), seed=0, has_alt=True)
    with pytest.raises(ValueError, match=r"frame 0: alt is None, but the localizer was made with has_alt=True"):
        online.step(frames[0][1], 0.0)
    online.step(frames[0][1], 0.0, 8.0, alt=150.0)
    with pytest.raises(ValueError, match=r"frame 1: t = 0.0 s, expected later than the last frame's 0.0 s"):
        online.step(frames[1][1], 0.0, 8.0, alt=150.0)
    with pytest.raises(ValueError, match=r"frame 1: vx = nan, alt = inf, expected finite numbers"):
        online.step(frames[1][1], 1.0, float("nan"), alt=float("inf"), yaw=float("nan"))  # (yaw: no compass, unused)
    with pytest.raises(ValueError, match=r"frame 1: motion yaw_rate = nan, expected finite numbers"):
        online.step(frames[1][1], 1.0, alt=150.0, motion=(8.0, 0.0, float("nan")))
    estimated = OnlineLocalizer(smap, CAM, _cfg(), seed=0)  # has_alt=False: an altitude given is not used, and said so
    with pytest.warns(UserWarning, match=r"alt given, but the localizer was made with has_alt=False"):
        estimated.step(frames[0][1], 0.0, 8.0, alt=150.0)
    compass = OnlineLocalizer(smap, CAM, from_dict(LocalizeConfig, dict(_raw(), use_compass=True)), seed=0)
    with pytest.raises(ValueError, match=r"frame 0: yaw is None, but the config has use_compass: true"):
        compass.step(frames[0][1], 0.0)
    import warnings

    with warnings.catch_warnings():  # the batch run with the telemetry's altitude switched off: no such warning
        warnings.simplefilter("error")
        localize_flight(smap, CAM, frames, tel, from_dict(LocalizeConfig, dict(_raw(), use_telemetry_alt=False)), seed=0)
    # the batch run: a label frame the telemetry has no row for is named
    with pytest.raises(ValueError, match=r"label frame 7: no telemetry row with that frame index \(telemetry frames 0..2, 3 rows\)"):
        localize_flight(smap, CAM, [frames[0], (7, frames[1][1])], tel, _cfg(), seed=0)


def test_unknown_altitude_is_estimated(smap):
    gt, tel, frames = _flight(smap, n=30, alt=180.0)
    tel_no_alt = Telemetry(tel.frame, tel.t, tel.vx, tel.vy, tel.yaw_rate)
    res = localize_flight(smap, CAM, frames, tel_no_alt, _cfg(filter={"n_particles": 8000}), seed=0)
    m = compute_metrics(res.trajectory, gt, res.covariances)
    assert m["convergence_index"] is not None
    assert m["rmse_m"] < 8.0 and m["alt_rel_error"] < 0.08


@pytest.mark.parametrize("has_alt", [True, False])
def test_look_alike_probes_cover_other_altitudes_when_altitude_is_unknown(smap, has_alt):
    """A frame seen from the wrong altitude can match elsewhere at another scale: with no alt column
    the convergence test must also probe other altitude layers, not only the estimate's."""
    gt, tel, frames = _flight(smap, n=2, alt=180.0)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=has_alt)
    obs = loc.start(frames[0][1], 180.0 if has_alt else None)
    est = loc.pf.estimate()
    est.mean[:] = [gt.x[0], gt.y[0], 180.0, gt.yaw[0]]
    seen = []
    ll = loc.sensor.log_likelihood
    loc.sensor.log_likelihood = lambda st, o: (seen.append(st.copy()), ll(st, o))[1]
    margin, fit = loc.probe_margin(est, obs, np.random.default_rng(1))
    assert loc._rivals.shape == (loc.cfg.convergence.probe_rivals, 4)  # the best look-alikes are kept
    probes = seen[-1]
    own = set(map(tuple, loc.pf.particles.states))  # the filter's own particles are probes too: leave them out
    ring_probes = probes[[tuple(p) not in own for p in probes]]
    assert ring_probes.shape[0] > 0
    alts = np.unique(np.round(ring_probes[:, 2], 3))
    if has_alt:
        assert np.all(np.isclose(ring_probes[:, 2], 180.0))
    else:
        assert alts.size >= 3 and alts.min() < 150.0 and alts.max() > 250.0
    assert np.isfinite(margin) and np.isfinite(fit)


def test_all_unknown_frame_is_predict_only(smap):
    gt, tel, frames = _flight(smap, n=6)
    frames[3] = (3, np.full((CAM.height, CAM.width), 255, np.uint8))
    res = localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    assert [r.predict_only for r in res.records] == [False, False, False, True, False, False]


def test_open_land_is_not_converged():
    """Few semantic cues: the filter must say so rather than report a confident wrong pose."""
    lab = np.full((500, 700), WORLD_CLASSES.index("ground"), np.uint8)
    lab[:, 690:] = WORLD_CLASSES.index("road")  # one road far away from the flight
    open_land = SemanticMap(lab, 1.0, WORLD_CLASSES)
    gt, tel, frames = _flight(open_land, n=15)
    res = localize_flight(open_land, CAM, frames, tel, _cfg(), seed=0)
    assert not res.trajectory.converged.any()


def test_mapping_must_be_covered_by_map_classes(smap):
    two = SemanticMap(np.zeros((50, 50), np.uint8), 1.0, ("ground", "road"))
    with pytest.raises(MappingError, match="'roof' maps to 'building', which the map does not have"):
        Localizer(two, CAM, LocalizeConfig(), np.random.default_rng(0))


def _write_flight(d, smap, frames, tel, gt=None):
    """A flight in the swapf file formats under ``d``: map.png, labels/, telemetry.csv, camera.yaml (gt.csv)."""
    write_map(d / "map.png", smap)
    for i, lab in frames:
        write_label_frame(d / "labels", i, lab)
    write_telemetry(d / "telemetry.csv", tel)
    write_camera(d / "camera.yaml", CAM)
    if gt is not None:
        write_gt(d / "gt.csv", gt)
    return d / "map.png", d / "labels", d / "telemetry.csv", d / "camera.yaml"


def test_cli_end_to_end(tmp_path, smap, capsys):
    from dataclasses import replace

    from localize.formats import read_poses
    from pipelines.cli import main

    gt, tel, frames = _flight(smap, n=12)
    tel = replace(tel, t=tel.t + 1718000000.123456)  # Unix times: diagnostics.csv wrote them as 1.718e+09
    gt = replace(gt, t=tel.t)
    _write_flight(tmp_path, smap, frames, tel, gt)
    out = tmp_path / "out"
    rc = main(["localize", "--map", str(tmp_path / "map.png"), "--labels", str(tmp_path / "labels"),
               "--telemetry", str(tmp_path / "telemetry.csv"), "--camera", str(tmp_path / "camera.yaml"),
               "--gt", str(tmp_path / "gt.csv"), "--out", str(out), "--quiet", "--set", "filter.n_particles=2000"])
    assert rc == 0
    for name in ("poses.csv", "poses.tum", "diagnostics.csv", "metrics.json", "trajectory.png", "error.png", "config.yaml"):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 12 and m["recall10_all"] >= 0.75 and m["recall10"] == 1.0
    header = (out / "diagnostics.csv").read_text().splitlines()[0].split(",")
    for col in ("ess", "particles", "resampled", "injected", "converged", "spread_m", "evidence", "window_margin",
                "label_fit", "label_fit_withheld"):
        assert col in header
    assert m["frames_withheld"] == 0  # right labels: no claim withheld
    rows = (out / "diagnostics.csv").read_text().splitlines()[1:]
    t_diag = [float(r.split(",")[header.index("t")]) for r in rows]
    assert t_diag == read_poses(out / "poses.csv").t.tolist() and len(set(t_diag)) == 12  # the same times, exactly
    # a missing label frame is a clear error, not a crash
    (tmp_path / "labels" / "000005.png").unlink()
    rc = main(["localize", "--map", str(tmp_path / "map.png"), "--labels", str(tmp_path / "labels"),
               "--telemetry", str(tmp_path / "telemetry.csv"), "--camera", str(tmp_path / "camera.yaml"),
               "--out", str(out), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "swapf localize: error:" in err and "labels" in err and "[5]" in err


def test_cli_confusion_weighs_the_classes(tmp_path, smap, capsys):
    """--confusion: the classes weigh by the segmenter's precision (recorded in config.yaml and
    metrics.json); a missing file is a clear error."""
    from pipelines.cli import main

    gt, tel, frames = _flight(smap, n=6)
    _write_flight(tmp_path, smap, frames, tel, gt)
    conf = tmp_path / "confusion.csv"
    write_confusion(conf, 0.7)
    base = ["localize", "--map", str(tmp_path / "map.png"), "--labels", str(tmp_path / "labels"),
            "--telemetry", str(tmp_path / "telemetry.csv"), "--camera", str(tmp_path / "camera.yaml"),
            "--gt", str(tmp_path / "gt.csv"), "--quiet", "--no-plots", "--set", "filter.n_particles=1000"]
    assert main(base + ["--out", str(tmp_path / "out"), "--confusion", str(conf)]) == 0
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    # precisions for the map's class shares: the test map's rare road gets most of the errors (0.28), and
    # every water prediction is wrong on a map without water pixels
    rel = m["class_reliability"]
    assert rel and all(0 <= v < 1 for v in rel.values()) and rel["road"] < 0.5 < rel["building"]
    assert rel["water"] == 0.0
    assert str(conf) in (tmp_path / "out" / "config.yaml").read_text()
    assert main(base + ["--out", str(tmp_path / "out2"), "--confusion", str(tmp_path / "nope.csv")]) == 2
    err = capsys.readouterr().err
    assert "--confusion: confusion matrix CSV not found" in err and "nope.csv" in err
    assert not (tmp_path / "out2" / "poses.csv").exists()
    # the config file's confusion and mapping errors name the config file
    (tmp_path / "c.yaml").write_text(f"observation:\n  confusion: {tmp_path / 'nope.csv'}\n")
    assert main(base + ["--out", str(tmp_path / "out3"), "--config", str(tmp_path / "c.yaml")]) == 2
    assert f"{tmp_path / 'c.yaml'} (with --set filter.n_particles=1000): observation.confusion: cannot read" in \
        capsys.readouterr().err
    assert main(base + ["--out", str(tmp_path / "out3"), "--set", f"observation.confusion={tmp_path / 'nope.csv'}"]) == 2
    assert "the built-in defaults (with --set filter.n_particles=1000 observation.confusion=" in capsys.readouterr().err
    (tmp_path / "c.yaml").write_text("mapping:\n  roof: roofs\n")
    assert main(base + ["--out", str(tmp_path / "out3"), "--config", str(tmp_path / "c.yaml")]) == 2
    assert f"{tmp_path / 'c.yaml'} (with --set filter.n_particles=1000): config mapping (UAV class -> map class)" in \
        capsys.readouterr().err
    one = tmp_path / "one.csv"
    one.write_text("not a matrix\n")
    assert main(base + ["--out", str(tmp_path / "out3"), "--confusion", str(one)]) == 2
    assert "its header ['not a matrix'] names no class columns" in capsys.readouterr().err
    assert not (tmp_path / "out3").exists()


class _FakeLocalizer:
    """The monitor's view of a localizer: the estimate's fit, the look-alike probe, relocalization."""

    def __init__(self):
        from types import SimpleNamespace

        self.fit, self.margin, self.probes, self.relocalized, self.explored = -10.0, 50.0, 0, 0, 0
        self.kappa = 0.5  # the labels' fit at the estimate
        self.dmap = SimpleNamespace(meters_per_pixel=1.0)

    def estimate_fit(self, e, obs):
        return self.fit

    def label_fit(self, pose, obs, tol_px):
        return self.kappa

    def probe_margin(self, e, obs, rng):
        self.probes += 1
        return self.margin, self.fit

    def relocalize(self, obs):
        self.relocalized += 1

    def reset_rivals(self):
        pass

    def inject_around(self, centres, fraction, sd_xy_m, sd_yaw_deg, weight):
        self.explored += 1
        return 0

    def rivals(self):
        return None


def _monitor():
    """A convergence monitor (default settings) over a fake localizer, and a compact converged estimate
    to feed it: the setup of the monitor tests below."""
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    cfg = ConvergenceConfig()
    loc = _FakeLocalizer()
    return cfg, loc, ConvergenceMonitor(loc, cfg, np.random.default_rng(0)), Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True)


class _WindowLocalizer(_FakeLocalizer):
    """One look-alike (x = 100) beats the estimate (x = 0, -10 nats on every frame) by 2 nats on the
    newest frame; on the earlier frames it scores ``gap`` nats below the estimate. Frames are ints."""

    def __init__(self, gap):
        from types import SimpleNamespace

        super().__init__()
        self.fit, self.margin, self.gap, self.newest = -10.0, 4.0, gap, 0
        self.sensor = SimpleNamespace(log_likelihood=self._ll)

    def probe_margin(self, e, obs, rng):
        self.newest = obs
        return super().probe_margin(e, obs, rng)

    def rivals(self):
        return np.array([[100.0, 0.0, 150.0, 0.0]])

    def refine(self, poses, obs, n, sd_xy_m, sd_yaw_deg):
        return poses

    def move_like(self, poses, ref, now):
        return poses + (now - ref)

    def _ll(self, poses, frame):
        rival = np.where(frame == self.newest, -8.0, -10.0 - self.gap)
        return np.where(poses[:, 0] > 50.0, rival, -10.0)


@pytest.mark.parametrize("gap, window_frames, confirmed_at", [
    (10.0, 6, 3),      # a chance match of one frame: the summed margin reaches 24 nats on the 4th frame
    (0.0, 6, None),    # a look-alike as good as the estimate along its track: never confirmed
    (10.0, 0, None),   # the window off: a per-frame margin of 4 nats never reaches evidence_min_nats 6
])
def test_multi_frame_margin_confirms_against_chance_matches_only(gap, window_frames, confirmed_at):
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    cfg = ConvergenceConfig(window_frames=window_frames, window_min_nats=24.0)
    loc = _WindowLocalizer(gap)
    mon = ConvergenceMonitor(loc, cfg, np.random.default_rng(0))
    e = Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True)
    outs = [mon.update(e, t)[0] for t in range(12)]
    assert (outs.index(True) if True in outs else None) == confirmed_at
    if window_frames:
        # 4 kept frames: -40 nats for the estimate against -8 + 3 x (-10 - gap) for the look-alike
        loc2 = _WindowLocalizer(gap)
        mon2 = ConvergenceMonitor(loc2, cfg, np.random.default_rng(0))
        for t in range(4):
            mon2.update(e, t)
        assert mon2.window_margin == pytest.approx(-40.0 - (-8.0 - 3 * (10.0 + gap)))


@pytest.mark.parametrize("window_lost_nats, track_search, relocalized_at", [
    (18.0, False, 4),     # 5 kept frames: -50 nats for the estimate against -8 + 4 x (-5) for the look-alike: -22
    (30.0, False, 6),     # 7 kept frames: -70 against -8 + 6 x (-5): -32
    (0.0, False, None),   # off: the evidence (EMA of -3 nats a frame) never reaches -lost_nats
    (18.0, True, None),   # off while the track search runs (the map-wide test there)
])
def test_an_unconfirmed_estimate_whose_track_trails_a_look_alike_relocalizes(window_lost_nats, track_search,
                                                                             relocalized_at):
    """The multi-frame test the other way: a compact, unconfirmed cloud on a wrong place loses a few nats a
    frame against a look-alike; once the look-alike's track leads by window_lost_nats it re-localizes."""
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    cfg = ConvergenceConfig(window_lost_nats=window_lost_nats)
    loc = _WindowLocalizer(-5.0)  # the look-alike scores -5 nats on the earlier frames, the estimate -10
    loc.margin = -3.0
    mon = ConvergenceMonitor(loc, cfg, np.random.default_rng(0), track_search=track_search)
    e = Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True)
    at = None
    for t in range(12):
        assert not mon.update(e, t)[0]
        if loc.relocalized and at is None:
            at = t
            assert mon.relocalized and mon.window_margin is None and mon.evidence == 0.0
    assert at == relocalized_at
    assert mon.evidence > -cfg.lost_nats  # the evidence alone would not have re-localized


class _HoldLocalizer(_WindowLocalizer):
    """The estimate (x = 0) fits at -10 nats on every frame. From frame ``turn`` on, a look-alike (x = 100)
    beats it by 15 nats a frame (a map error there); on the frames before, the look-alike's track scored
    ``gap`` nats below the estimate (-10 - gap), and the estimate won each frame's probe by 10 nats.
    With ``drop``, the estimate's own fit falls to -60 from ``turn`` on (a kidnapping), or on the frames
    ``drop`` lists. The labels' fit at the estimate (kappa) is ``kappa``, or ``dips`` on the frames it lists."""

    def __init__(self, gap, turn, drop=False, kappa=0.5, dips=()):
        super().__init__(gap)
        self.turn, self.drop, self.kappa, self.dips = turn, drop, kappa, dips

    def _dropped(self, frame):
        return (frame >= self.turn) if self.drop is True else np.isin(frame, list(self.drop or ()))

    def label_fit(self, pose, obs, tol_px):
        return 0.05 if obs in self.dips else self.kappa

    def probe_margin(self, e, obs, rng):
        self.newest = obs
        self.probes += 1
        self.fit = -60.0 if self._dropped(obs) else -10.0
        return (10.0 if obs < self.turn else self.fit - 5.0), self.fit

    def _ll(self, poses, frame):
        frame = np.asarray(frame)
        rival = np.where(frame >= self.turn, 5.0, -10.0 - self.gap)
        est = np.where(self._dropped(frame), -60.0, -10.0)
        return np.where(poses[:, 0] > 50.0, rival, est)


@pytest.mark.parametrize("gap, drop, kappa, hold_frames, kept", [
    (30.0, False, 0.5, 30, True),    # the look-alike's track fit badly before: the confirmation holds
    (30.0, False, 0.5, 0, False),    # the hold off: withdrawn once the evidence reaches -lost_nats / 2
    (30.0, False, 0.5, 12, False),   # the kept frames are all since the turn: withdrawn
    (0.0, False, 0.5, 30, False),    # the look-alike fit as well before: withdrawn
    (30.0, False, 0.1, 30, False),   # the labels barely fit at the estimate (a kidnapping whose fit fell
                                     # by less than lost_fit_drop_nats): withdrawn
    (30.0, True, 0.5, 30, False),    # the estimate's own fit collapsed (a kidnapping): withdrawn, re-localized
])
def test_confirmation_holds_while_the_track_since_tells_the_look_alike_apart(gap, drop, kappa, hold_frames, kept):
    """A look-alike that beats the estimate over a stretch of frames (a map error) takes the
    confirmation away only when the estimate's track over the last hold_frames converged frames no
    longer leads its track by window_min_nats, the labels' fit at the estimate falls below
    label_fit_min, or the estimate's own fit collapsed."""
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    turn = 10
    loc = _HoldLocalizer(gap, turn, drop, kappa)
    mon = ConvergenceMonitor(loc, ConvergenceConfig(hold_frames=hold_frames), np.random.default_rng(0))
    e = Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True)
    outs = [mon.update(e, t)[0] for t in range(turn + 12)]
    assert all(outs[2:turn])  # confirmed before the turn (evidence 7 after two frames)
    if not drop:  # (a re-localization starts the evidence over)
        assert mon.evidence < -0.5 * ConvergenceConfig().lost_nats  # the look-alike won the recent frames
    assert all(outs[turn:]) == kept
    assert mon.held == kept
    if kept:
        # the summed margin over the 22 kept frames: 10 x gap before the turn, -15 x 12 since
        assert mon.window_margin == pytest.approx(10 * gap - 15 * 12)
        # a frame without labels tests nothing: still held (it was withdrawn there, for good)
        assert mon.update(e, None)[0] and mon.held
        assert mon.update(e, turn + 12)[0] and mon.held
    assert (loc.relocalized > 0) == drop


def test_a_held_confirmation_outlasts_one_poor_frame():
    """Held (see above), one frame whose labels fit poorly and whose own fit collapses (strong noise, a
    changed building) neither withdraws it nor re-localizes: the labels' fit is the median of the
    stretch's last three tested frames, and a held confirmation re-localizes only when its test fails.
    (Re-localizing there lost the right place, strong_changed seed 6: RMSE 3 -> 756 m.) Two such frames
    in a row, as after a kidnapping, do."""
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    e = Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True)
    for dips, kept in (((18,), True), ((18, 19), False)):
        loc = _HoldLocalizer(30.0, 10, drop=dips, dips=dips)
        mon = ConvergenceMonitor(loc, ConvergenceConfig(), np.random.default_rng(0))
        outs, evidence = [], []
        for t in range(22):
            outs.append(mon.update(e, t)[0])
            evidence.append(mon.evidence)
        assert all(outs[2:18])  # held from frame 13 on
        assert evidence[18] <= -ConvergenceConfig().lost_nats  # on the poor frame the evidence alone says lost
        assert all(outs[18:]) == kept and (loc.relocalized == 0) == kept


def test_multi_frame_margin_restarts_when_another_cluster_wins():
    """A jump of the estimate beyond probe_exclusion_m empties the kept frames: they were another track."""
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    mon = ConvergenceMonitor(_WindowLocalizer(10.0), ConvergenceConfig(), np.random.default_rng(0))
    for t in range(3):
        mon.update(Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True), t)
    far = Estimate(np.array([300.0, 0.0, 0.0, 0.0]), np.eye(4), 1.0, 1.0, 1, True)
    assert not mon.update(far, 3)[0] and mon.window_margin is None  # one kept frame, not four
    assert len(mon._hist) == 1


def test_the_jump_test_follows_the_distance_flown():
    """The kept frames are one track however far the vehicle flies between them: the newest kept
    estimate is dead-reckoned to the current frame (``move``) before the jump test. At 60 m a frame
    (more than probe_exclusion_m, 50 m) the frames are all kept; an estimate 300 m off that track is a
    jump."""
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor

    mon = ConvergenceMonitor(_FakeLocalizer(), ConvergenceConfig(), np.random.default_rng(0))
    yaw = 0.5 * np.pi  # heading +x: forward speed vx moves x by vx dt

    def at(x):
        return Estimate(np.array([x, 0.0, 150.0, yaw]), np.eye(4), 1.0, 1.0, 1, True)

    for t in range(4):
        if t:
            mon.move(60.0, 0.0, 0.0, 1.0)
        mon.update(at(60.0 * t), t)
        assert not mon.jumped
    assert len(mon._hist) == 4
    mon.move(60.0, 0.0, 0.0, 1.0)
    mon.update(at(240.0 + 300.0), 4)
    assert mon.jumped and len(mon._hist) == 1
    # frames without labels in between: the head keeps moving, the frames kept stay one track
    mon.move(60.0, 0.0, 0.0, 1.0)
    mon.update(at(600.0), None)
    mon.move(60.0, 0.0, 0.0, 1.0)
    mon.update(at(660.0), 6)
    assert not mon.jumped and len(mon._hist) == 2


def test_a_jump_to_another_track_starts_the_confirmation_over():
    """When another cluster wins (the estimate jumps beyond probe_exclusion_m), the evidence, the
    confirmation and the fit level were the old track's: the new estimate is not claimed until its
    own probes confirm it."""
    from localize.estimate import Estimate

    cfg, loc, mon, e = _monitor()
    for _ in range(6):
        assert mon.update(e, "frame")[0]
    assert mon.fit_ref is not None and mon.evidence > 3 * cfg.evidence_min_nats
    loc.margin = 4.0  # the new place: a look-alike margin that alone confirms nothing (4 < 6 nats)
    probes = loc.probes
    far = Estimate(np.array([300.0, 0.0, 0.0, 0.0]), np.eye(4), 1.0, 1.0, 1, True)
    assert not mon.update(far, "frame")[0]
    assert mon.jumped and loc.probes == probes + 1  # probed at once, not on the old schedule
    assert not mon.confident and mon.fit_ref is None
    assert mon.evidence == pytest.approx((1 - cfg.evidence_decay) * 4.0)  # its own evidence only
    # negative evidence (look-alikes won lately) is not the old place's support: a jump keeps it
    d = cfg.evidence_decay
    mon.evidence = -5.0
    mon.update(far, "frame")  # on the new track: no jump, evidence d (-5) + (1 - d) 4
    assert not mon.jumped
    mon.update(e, "frame")  # back to the origin: a jump, with negative evidence
    assert mon.jumped
    assert mon.evidence == pytest.approx(d * (d * -5.0 + (1 - d) * 4.0) + (1 - d) * 4.0)


def test_a_jump_to_the_look_alike_that_won_is_not_found_lost_on_its_frame():
    """In an ambiguous stretch the evidence can sink far below -lost_nats while the estimate still fits
    (no re-localization). When the cloud then jumps to the look-alike that was winning, the fit level
    went with the old place: on the jump's frame that alone does not re-localize the new place (which
    would restart the track search and discard the lead that moved the cloud); a real fit drop would."""
    from localize.estimate import Estimate

    cfg, loc, mon, e = _monitor()
    for _ in range(3):
        mon.update(e, "frame")
    assert mon.fit_ref is not None
    loc.margin = -60.0  # look-alikes win, the fit holds: ambiguous, not lost
    for _ in range(12):
        mon.update(e, "frame")
    assert mon.evidence < -40.0 and loc.relocalized == 0
    loc.margin = 15.0  # the cloud jumps to the winner, which beats every look-alike by 15 nats
    far = Estimate(np.array([300.0, 0.0, 0.0, 0.0]), np.eye(4), 1.0, 1.0, 1, True)
    mon.update(far, "frame")
    assert mon.jumped and loc.relocalized == 0 and mon.fit_ref is None
    assert mon.evidence <= -cfg.lost_nats  # the old place's caution is kept (negative evidence)
    for _ in range(8):  # its own margins lift the evidence: confirmed in the end
        confirmed = mon.update(far, "frame")[0]
    assert confirmed and not mon.jumped


def test_the_estimates_fit_ignores_heavy_particles_of_another_cluster(smap):
    """The estimate's fit is its own: a heavy particle 300 m away that fits the frame (a look-alike,
    here the true pose) must not lift it, or a kidnapped estimate would never see its fit drop."""
    from localize.estimate import Estimate

    truth = np.array([350.0, 250.0, 150.0, 0.3])
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    obs = loc.start(render(smap, CAM, truth), 150.0)
    wrong = np.array([200.0, 500.0, 150.0, 0.3])
    rng = np.random.default_rng(1)
    states = np.vstack([wrong + rng.normal(0, [2.0, 2.0, 0.0, 0.01], (2000, 4)), np.repeat(truth[None], 20, 0)])
    log_w = np.concatenate([np.full(2000, -1.0), np.zeros(20)])  # the 20 true-pose particles are the heaviest
    loc.pf.particles = ParticleSet(states, log_w)
    e = Estimate(wrong.copy(), np.eye(4), 0.99, 2.0, 2, True)
    own = loc.sensor.log_likelihood(np.vstack([wrong[None], states[:2000]]), obs).max()
    at_truth = float(loc.sensor.log_likelihood(truth[None], obs)[0])
    assert at_truth > own + 10.0  # the other cluster fits far better
    assert loc.estimate_fit(e, obs) <= own + 1e-9
    near_truth = Estimate(truth + [5.0, 0.0, 0.0, 0.0], np.eye(4), 0.01, 2.0, 2, True)
    assert loc.estimate_fit(near_truth, obs) >= at_truth  # its own heavy particles count


def test_monitor_probes_at_once_when_the_fit_drops_and_keeps_its_reference():
    cfg, loc, mon, e = _monitor()
    outs = [mon.update(e, "frame")[0] for _ in range(12)]
    assert outs[-1]
    # probed on frames 0-2 (until the evidence reaches 3 x evidence_min_nats), then every probe_every (5):
    # frame 7; 12 frames, 4 probes (a bound of < 12 let probing every 2nd frame pass: review finding)
    assert cfg.probe_every == 5 and loc.probes == 4
    assert loc.explored == 0  # confirmed on its first frame: nothing to explore
    ref = mon.fit_ref
    assert ref == pytest.approx(-10.0)
    assert mon.update(e, "frame")[1] is None  # confirmed and still fitting: nothing reseeded
    # kidnapped: the estimate no longer fits and a look-alike explains the frame far better
    loc.fit, loc.margin = -100.0, -150.0
    probes = loc.probes
    first, inject = mon.update(e, "frame")
    assert inject == cfg.reseed_fraction  # the cloud may be compact on a place it has left: fresh poses too
    assert loc.probes == probes + 1  # probed on the very frame the fit dropped, not at the next schedule
    assert not first and mon.fit_ref == ref  # no longer claimed; the drop did not drag the reference down
    assert loc.explored == 1  # its fit collapsed: explored around
    mon.update(e, "frame")
    assert loc.relocalized == 1 and loc.explored == 1  # lost on the next frame: re-localized (no exploring)


def test_monitor_reference_ignores_frames_a_look_alike_wins_clearly():
    """After a kidnapping the fit can fall by less than lost_fit_drop_nats on the first frames while
    the estimate is still confident; those frames (a look-alike better by lost_nats or more) must not
    lower the fit reference, or the later, deeper drop never counts as one and the filter stays lost
    (accuracy benchmark, kidnap seed 13: not re-localized until 29 frames after the jump; now it
    re-converges 13 frames after it)."""
    cfg, loc, mon, e = _monitor()
    for _ in range(12):
        mon.update(e, "frame")
    ref = mon.fit_ref
    assert ref == pytest.approx(-10.0) and mon.confident
    # the jump: the fit falls 30 nats (< lost_fit_drop_nats 40), a look-alike wins by 25 (>= lost_nats 20)
    loc.fit, loc.margin = ref - 30.0, -25.0
    mon._since_probe = cfg.probe_every  # probe now (the scheduled probe)
    probes = loc.probes
    mon.update(e, "frame")
    assert loc.probes == probes + 1 and mon.confident  # probed, still confident (the evidence's history)
    assert mon.fit_ref == pytest.approx(ref)
    # a mildly ambiguous frame (margin above -lost_nats) still updates the level
    loc.fit, loc.margin = ref - 5.0, -5.0
    mon.confident = True
    mon._since_probe = cfg.probe_every  # probe now
    mon.update(e, "frame")
    assert mon.fit_ref == pytest.approx(0.8 * ref + 0.2 * (ref - 5.0))


def test_kept_rivals_move_with_the_estimate_in_their_own_heading(smap):
    """A look-alike kept from the last probe moves as the vehicle would have moved had it been there:
    the estimate's body-frame displacement, applied in the rival's heading (motion-model conventions)."""
    from types import SimpleNamespace

    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    vx, vy = 8.0, 1.5

    def moved_by(yaw):  # MotionModel kinematics for one second at body velocity (vx, vy)
        return np.array([vx * np.sin(yaw) + vy * np.cos(yaw), vy * np.sin(yaw) - vx * np.cos(yaw)])

    ref = np.array([300.0, 200.0, 150.0, 0.4])
    rival = np.array([[100.0, 400.0, 150.0, -2.0]])
    loc._rivals, loc._rival_ref = rival.copy(), ref.copy()
    now = ref + np.r_[moved_by(ref[3]), 5.0, 0.1]
    out = loc._moved_rivals(SimpleNamespace(mean=now))
    assert np.allclose(out[0, :2], rival[0, :2] + moved_by(rival[0, 3]))
    assert np.allclose(out[0, 2:], [155.0, -1.9])
    loc.reset_rivals()
    assert loc._moved_rivals(SimpleNamespace(mean=now)) is None


def test_moving_a_look_alike_back_in_time_undoes_moving_it_forward(smap):
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    ref, now = np.array([300.0, 200.0, 150.0, 0.4]), np.array([309.0, 195.0, 152.0, 0.5])
    poses = np.array([[100.0, 400.0, 150.0, -2.0], [500.0, 100.0, 140.0, 3.0]])
    there = loc.move_like(poses, ref, now)
    assert np.allclose(loc.move_like(there, now, ref), poses)
    assert np.allclose(loc.move_like(ref[None], ref, now)[0], now)  # the estimate itself follows its track


def test_refining_a_coarse_look_alike_finds_a_better_nearby_pose(smap):
    """A probe's pose is coarse (30 deg yaw steps); refine returns the best of it and its jittered copies."""
    gt, tel, frames = _flight(smap, n=1, alt=150.0)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    obs = loc.observe(frames[0][1])
    loc.adapt_likelihood(2.0)  # a converged cloud's likelihood width
    truth = np.array([gt.x[0], gt.y[0], 150.0, gt.yaw[0]])
    coarse = np.vstack([truth + [4.0, -3.0, 0.0, np.radians(12.0)], truth + [200.0, 100.0, 0.0, 1.0]])
    out = loc.refine(coarse, obs, 64, 4.0, 8.0)
    before, after = loc.sensor.log_likelihood(coarse, obs), loc.sensor.log_likelihood(out, obs)
    assert np.all(after >= before) and after[0] > before[0] + 5.0  # about 7-9 nats over seeds
    assert np.hypot(*(out[0, :2] - truth[:2])) < np.hypot(4.0, 3.0)
    assert np.allclose(loc.refine(coarse, obs, 0, 4.0, 8.0), coarse)


def test_a_relocalization_on_the_first_frame_pools_the_cloud_before_that_frame(smap):
    """The pooled old cloud must be the prior (the candidates before the first frame weighed them), as on
    later frames; the resampled cloud would count the first frame's likelihood twice for the old particles."""
    gt, tel, frames = _flight(smap, n=2, alt=150.0)
    cfg = _cfg()
    loc = Localizer(smap, CAM, cfg, np.random.default_rng(0), has_alt=True)
    obs = loc.start(frames[0][1], 150.0)
    prior = loc.pf.predicted
    m = cfg.filter.n_particles * cfg.init.oversample
    assert prior is not None and prior.states.shape == (m, 4) and np.allclose(prior.log_w, -np.log(m))
    assert not np.array_equal(prior.states[: loc.pf.particles.states.shape[0]], loc.pf.particles.states)
    seen = []
    ll = loc.sensor.log_likelihood
    loc.sensor.log_likelihood = lambda st, o: (seen.append(st.copy()), ll(st, o))[1]
    fresh = loc.relocalize(obs)  # runs on frame 0
    np.testing.assert_array_equal(seen[-1][:m], prior.states)  # the pool starts with the prior, all m of it
    assert loc.pf.particles.states.shape[0] == cfg.filter.n_particles
    # the fresh candidates kept, for diagnostics.csv's 'injected' (it read 0 on a re-localization frame)
    assert 0 < fresh <= cfg.filter.n_particles


def test_relocalization_draws_candidates_around_the_kept_rivals(smap):
    """Lost on a wrong pose while a kept look-alike is the true one: re-localizing must find it."""
    gt, tel, frames = _flight(smap, n=2, alt=150.0)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    obs = loc.start(frames[0][1], 150.0)
    truth = np.array([gt.x[0], gt.y[0], 150.0, gt.yaw[0]])
    wrong = loc.pf.particles.states.copy()
    wrong[:, :2] = truth[:2] + [250.0, 150.0] + np.random.default_rng(1).normal(0, 2, (wrong.shape[0], 2))
    loc.pf.initialize(wrong)
    loc._rivals, loc._rival_ref = truth[None].copy(), truth.copy()
    loc.relocalize(obs)
    near = np.hypot(*(loc.pf.particles.states[:, :2] - truth[:2]).T) < 10.0
    assert near.mean() > 0.5 and loc._rivals is None


def test_relocalization_without_rivals_searches_the_yaw_at_the_proposal_places(smap):
    """Lost after a kidnapping, with no kept look-alike near the new place: the fresh candidates
    straight from the proposal rarely have the right yaw; the searched share of them finds the pose."""
    gt, tel, frames = _flight(smap, n=2, alt=150.0)
    truth = np.array([gt.x[0], gt.y[0], 150.0, gt.yaw[0]])

    def near_truth(search_fraction, seed):
        loc = Localizer(smap, CAM, _cfg(convergence={"reseed_search_fraction": search_fraction}),
                        np.random.default_rng(seed), has_alt=True)
        obs = loc.start(frames[0][1], 150.0)
        wrong = loc.pf.particles.states.copy()
        wrong[:, :2] = truth[:2] + [250.0, 150.0] + loc.rng.normal(0, 2, (wrong.shape[0], 2))
        loc.pf.initialize(wrong)
        loc.relocalize(obs)
        p = loc.pf.particles.states
        dyaw = np.abs(np.angle(np.exp(1j * (p[:, 3] - truth[3]))))
        return float(np.mean((np.hypot(*(p[:, :2] - truth[:2]).T) < 10.0) & (dyaw < np.radians(10.0))))

    for seed in range(3):
        assert near_truth(0.0, seed) < 0.4  # 20-24 % over seeds 0-5 (a small map)
        assert near_truth(0.5, seed) > 0.7  # 85-92 %


def test_reseeding_searches_the_yaw_at_the_proposal_places(smap):
    """Sensor resetting while the cloud is spread: fresh poses straight from the ring proposal have a
    random yaw, so hardly any lands near the true pose; the searched share (ring places x probe yaws,
    the best refined) does."""
    gt, tel, frames = _flight(smap, n=1, alt=150.0)
    truth = np.array([gt.x[0], gt.y[0], 150.0, gt.yaw[0]])

    def near_truth(search_fraction, seed=0):
        loc = Localizer(smap, CAM, _cfg(convergence={"reseed_search_fraction": search_fraction}),
                        np.random.default_rng(seed), has_alt=True)
        loc._alt_now = 150.0
        obs = loc.observe(frames[0][1])
        poses = loc._recovery_sampler(500, loc.rng, {"semantic": obs})
        dyaw = np.abs(np.angle(np.exp(1j * (poses[:, 3] - truth[3]))))
        return float(np.mean((np.hypot(*(poses[:, :2] - truth[:2]).T) < 10.0) & (dyaw < np.radians(10.0))))

    for seed in range(3):
        assert near_truth(0.0, seed) < 0.1  # 1-5 % over seeds 0-5 (a small map)
        assert near_truth(1.0, seed) > 0.6  # 86-99 %
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    loc._alt_now = 150.0
    obs = loc.observe(frames[0][1])
    best = loc.searched_poses(obs, loc.rng, 200, 16)
    assert best.shape == (16, 4) and np.all(best[:, 2] == 150.0)
    d = np.hypot(*(best[:, :2] - truth[:2]).T)
    assert d.min() < 5.0 and np.abs(np.angle(np.exp(1j * (best[d.argmin(), 3] - truth[3])))) < np.radians(5.0)


def _track_from_offset(smap, explore_fraction, n=5, seed=0, trusted=False):
    """A compact cloud 12.7 m off the true pose (right yaw), tracked for n - 1 frames with the monitor;
    returns the position errors per frame and the monitor."""
    from localize.motion import Control
    from localize.swapf.convergence import ConvergenceMonitor

    gt, tel, frames = _flight(smap, n=n, alt=150.0)
    cfg = _cfg(convergence={"explore_fraction": explore_fraction})
    rng = np.random.default_rng(seed)
    loc = Localizer(smap, CAM, cfg, rng, has_alt=True)
    obs = loc.start(frames[0][1], 150.0)
    off = np.tile([gt.x[0] + 9.0, gt.y[0] - 9.0, 150.0, gt.yaw[0]], (loc.pf.particles.n, 1))
    off[:, :2] += rng.normal(0, 1.5, (off.shape[0], 2))
    loc.pf.initialize(off)
    mon = ConvergenceMonitor(loc, cfg.convergence, rng)
    if trusted:
        mon.fit_ref = 0.0  # as if confirmed earlier and still fitting at that level
    e = loc.pf.estimate()
    mon.update(e, obs)
    errs = []
    for i in range(1, n):
        u = Control(float(tel.vx[i - 1]), float(tel.vy[i - 1]), float(tel.yaw_rate[i - 1]), 150.0)
        loc.sensor.adapt(e.spread_m)
        obs = loc.observe(frames[i][1])
        e = loc.pf.step(u, float(tel.t[i] - tel.t[i - 1]), {"semantic": obs}).estimate
        mon.update(e, obs)
        errs.append(float(np.hypot(e.mean[0] - gt.x[i], e.mean[1] - gt.y[i])))
    return errs, mon


def test_exploration_finds_the_pose_next_to_an_unconfirmed_cloud(smap):
    """A cloud collapsed 12.7 m off the truth only diffuses towards it; redrawing a tenth of it around
    the unconfirmed estimate finds the better fit within three frames."""
    errs, mon = _track_from_offset(smap, 0.1)
    assert errs[2] < 3.0 and errs[-1] < 2.0, errs
    assert mon.fit_ref is not None  # and the estimate got confirmed
    errs0, _ = _track_from_offset(smap, 0.0)
    assert errs0[2] > 5.0, errs0  # without it: still metres off


def test_exploration_leaves_a_confirmed_fitting_estimate_alone(smap):
    """An estimate confirmed before and still fitting is not spread (in a misleading stretch the extra
    spread would feed on itself): the particles stay where the filter put them."""
    errs, _ = _track_from_offset(smap, 0.1, n=4, trusted=True)
    errs0, _ = _track_from_offset(smap, 0.0, n=4, trusted=True)
    assert np.allclose(errs, errs0)


def test_label_frames_of_another_size_than_the_camera_are_a_clear_error(tmp_path, smap):
    from localize.formats import FormatError
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=3)
    frames[1] = (1, frames[1][1][:80, :120])
    args = _write_flight(tmp_path, smap, frames, tel)
    with pytest.raises(FormatError, match=r"000001.png: label frame is 120x80, expected 160x160 from .*camera.yaml"):
        localize_from_files(*args, tmp_path / "out", _cfg(), progress=False, plots=False)
    assert not (tmp_path / "out").exists()  # nothing written for a run that failed


def test_output_folder_and_ground_truth_are_checked_before_the_run(tmp_path, smap, capsys):
    from localize.formats import FormatError, Trajectory
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=6)
    args = _write_flight(tmp_path, smap, frames, tel)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(FormatError, match=r"afile: --out is a file, expected a folder"):
        localize_from_files(*args, tmp_path / "afile", _cfg(), progress=False, plots=False)
    # ground truth of other frames: an error naming it, before anything is written
    far = Trajectory(gt.frame + 100, gt.x, gt.y, gt.alt, gt.yaw)
    write_gt(tmp_path / "far.csv", far)
    with pytest.raises(FormatError, match=r"far.csv: ground truth has frames 100-105, none of the flight's 0-5"):
        localize_from_files(*args, tmp_path / "out", _cfg(), gt_path=tmp_path / "far.csv", progress=False, plots=False)
    assert not (tmp_path / "out").exists()
    # ground truth for part of the flight: a warning; frames counts the localized frames, gt_frames the scored ones
    part = Trajectory(gt.frame[:3], gt.x[:3], gt.y[:3], gt.alt[:3], gt.yaw[:3])
    write_gt(tmp_path / "part.csv", part)
    capsys.readouterr()
    s = localize_from_files(*args, tmp_path / "out", _cfg(), gt_path=tmp_path / "part.csv", progress=False, plots=False)
    assert "warning:" in capsys.readouterr().err and (s["frames"], s["gt_frames"]) == (6, 3)
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["frames"] == 6


def test_a_rerun_into_the_same_folder_leaves_no_stale_outputs(tmp_path, smap):
    """Without --gt (or plots) a rerun removes the metrics and plots of an earlier run in that folder:
    they would sit beside the new poses as if they described them."""
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=3)
    args = _write_flight(tmp_path, smap, frames, tel, gt)
    out = tmp_path / "out"
    localize_from_files(*args, out, _cfg(), gt_path=tmp_path / "gt.csv", progress=False, plots=True)
    assert all((out / n).is_file() for n in ("metrics.json", "trajectory.png", "error.png"))
    localize_from_files(*args, out, _cfg(), seed=3, progress=False, plots=False)
    assert (out / "poses.csv").is_file()
    assert not any((out / n).exists() for n in ("metrics.json", "trajectory.png", "error.png"))


def test_an_unusable_map_is_an_error_and_a_tiny_one_a_warning(tmp_path, smap, capsys):
    from localize.formats import FormatError
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=2)
    blank = SemanticMap(np.full_like(smap.labels, 255), smap.meters_per_pixel, smap.classes)
    args = _write_flight(tmp_path, blank, frames, tel)
    with pytest.raises(FormatError, match=r"map.png: every pixel is 255 \(unknown\): no map class to localize on"):
        localize_from_files(*args, tmp_path / "out", _cfg(), progress=False, plots=False)
    assert not (tmp_path / "out").exists()
    tiny = SemanticMap(smap.labels[:40, :50].copy(), smap.meters_per_pixel, smap.classes)
    write_map(tmp_path / "tiny.png", tiny)
    capsys.readouterr()
    localize_from_files(tmp_path / "tiny.png", *args[1:], tmp_path / "out2", _cfg(), progress=False, plots=False)
    assert re.search(r"warning: .*tiny.png: the map \(50 x 40 m\) is narrower than one frame's footprint \(173 m wide at "
                     r"150 m altitude\)", capsys.readouterr().err)
    # a strip: long, but narrower than the footprint (the longer side alone did not warn)
    write_map(tmp_path / "strip.png", SemanticMap(smap.labels[:40].copy(), smap.meters_per_pixel, smap.classes))
    localize_from_files(tmp_path / "strip.png", *args[1:], tmp_path / "out3", _cfg(), progress=False, plots=False)
    assert re.search(r"strip.png: the map \(700 x 40 m\) is narrower than one frame's footprint", capsys.readouterr().err)


def test_a_map_without_a_mapped_class_is_named_by_localize_from_files(tmp_path, smap):
    """The mapping's error from files names the map file (the localizer's own check cannot)."""
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=2)
    args = _write_flight(tmp_path, smap, frames, tel)
    two = SemanticMap(np.where(smap.labels < 2, smap.labels, 0).astype(np.uint8), smap.meters_per_pixel,
                      ("ground", "road"))
    write_map(tmp_path / "two.png", two)
    with pytest.raises(MappingError, match=r"against the classes of .*two.png: class 'roof' maps to 'building', which the "
                                           r"map does not have"):
        localize_from_files(tmp_path / "two.png", *args[1:], tmp_path / "out", _cfg(), progress=False, plots=False)
    assert not (tmp_path / "out").exists()


def test_relocalization_weighs_the_predicted_cloud_once(smap, monkeypatch):
    """The pool holds the cloud as predicted for the frame (not the cloud already weighed with it): the
    resampling weights of the old particles are their predicted weights times this frame's likelihood
    once. Without resampling in the step the weighed cloud has the same states, so only the weights
    tell the two apart."""
    import localize.swapf.localizer as L
    from localize.motion import Control

    gt, tel, frames = _flight(smap, n=2, alt=150.0)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    loc.start(frames[0][1], 150.0)
    obs = loc.observe(frames[1][1])
    loc.pf.step(Control(float(tel.vx[0]), float(tel.vy[0]), float(tel.yaw_rate[0]), 150.0), 1.0, {"semantic": obs})
    predicted = loc.pf.predicted
    # the case that matters: the weighed cloud's weights are not the predicted ones
    assert not np.allclose(loc.pf.particles.log_w, predicted.log_w)
    n, m = loc.pf.particles.n, loc.pf.particles.n * loc.cfg.init.oversample
    seen, betas, drawn = [], [], []
    ll = loc.sensor.log_likelihood
    loc.sensor.log_likelihood = lambda st, o: (seen.append((st.copy(), ll(st, o))), seen[-1][1])[1]
    temper = L.temper
    monkeypatch.setattr(L, "temper", lambda *a: (betas.append(temper(*a)), betas[-1])[1])
    systematic = L.systematic
    monkeypatch.setattr(L, "systematic", lambda w, k, rng: (drawn.append(w.copy()), systematic(w, k, rng))[1])
    loc.relocalize(obs)
    states, lik = seen[-1]
    np.testing.assert_array_equal(states[:predicted.n], predicted.states)
    beta = betas[-1] if betas else 1.0
    prior = np.concatenate([np.log(0.5) + predicted.log_w, np.full(m, np.log(0.5) - np.log(m))])
    expected = np.exp(prior + beta * lik - (prior + beta * lik).max())
    np.testing.assert_allclose(drawn[-1], expected / expected.sum(), rtol=1e-9, atol=1e-15)


def test_a_measured_altitude_outside_the_prior_range_is_used_as_measured(smap):
    """motion.alt_min..alt_max bound the estimated altitude; an 80 m telemetry altitude stays 80 m (not 100)."""
    gt, tel, frames = _flight(smap, n=3, alt=80.0)
    res = localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    assert _cfg().motion.alt_min == 100.0 and np.allclose(res.trajectory.alt, 80.0, atol=3.0)


def test_plot_snapshots_do_not_change_the_trajectory(smap):
    """The trajectory plot's particle snapshots draw from their own stream."""
    gt, tel, frames = _flight(smap, n=8)
    a = localize_flight(smap, CAM, frames, tel, from_dict(LocalizeConfig, {**_raw(), "snapshot_frames": 0}), seed=3)
    b = localize_flight(smap, CAM, frames, tel, from_dict(LocalizeConfig, {**_raw(), "snapshot_frames": 4}), seed=3)
    assert not a.snapshots and len(b.snapshots) == 4
    np.testing.assert_array_equal(a.trajectory.poses, b.trajectory.poses)
    # a flight whose label frames start at row 3: the snapshots spread over the rows the filter steps (they
    # were spread from row 0, and the rows before the first frame, never stepped, took some of them)
    late = localize_flight(smap, CAM, frames[3:], tel, from_dict(LocalizeConfig, {**_raw(), "snapshot_frames": 4}),
                           seed=3)
    assert sorted(late.snapshots) == [3, 4, 5, 7]


def test_first_frame_is_weighed_also_without_oversampling(smap):
    """init.oversample 1 (the paper configs): N candidates weighed on frame 0 and resampled (plain SIR)."""
    gt, tel, frames = _flight(smap, n=1)
    loc = Localizer(smap, CAM, _cfg(init={"oversample": 1}), np.random.default_rng(0), has_alt=True)
    calls = []
    ll = loc.sensor.log_likelihood
    loc.sensor.log_likelihood = lambda st, o: (calls.append(st.shape[0]), ll(st, o))[1]
    loc.start(frames[0][1], 150.0)
    assert calls == [3000]
    assert np.unique(loc.pf.particles.states, axis=0).shape[0] < 3000  # resampled by those weights


def test_after_relocalization_the_likelihood_is_broad_again(smap, monkeypatch):
    """A re-localization pools fresh candidates: the next frame starts coarse (sigma_max), not at the
    width of the compact cloud before it."""
    from localize.swapf.sensor import SemanticSensorModel

    gt, tel, frames = _flight(smap, n=14)
    relocs, widths = [], []
    probes = []

    def probe(self, e, obs, rng):  # a look-alike wins the first three probes, then the estimate
        probes.append(1)
        return (-100.0 if len(probes) <= 3 else 50.0), 0.0

    monkeypatch.setattr(Localizer, "probe_margin", probe)
    orig_relo, orig_adapt = Localizer.relocalize, SemanticSensorModel.adapt
    monkeypatch.setattr(Localizer, "relocalize", lambda self, obs, *a, **k: (orig_relo(self, obs, *a, **k), relocs.append(len(widths)))[0])
    monkeypatch.setattr(SemanticSensorModel, "adapt", lambda self, s: (widths.append(s), orig_adapt(self, s))[1])
    localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    assert relocs, "the forced look-alike never triggered a re-localization"
    for k in relocs:
        if k < len(widths):
            assert widths[k] is None  # the next frame's adapt after the re-localization: broad
    assert any(w is not None for w in widths)  # and coarse to fine otherwise


def test_the_compass_weighs_the_localizers_own_candidates_too(smap):
    """use_compass: the first frame's candidates (and re-localizations, probes) were weighed by the
    semantic term only, so most of the first cloud sat at headings the compass rules out (review finding:
    39 % within 15 deg of the compass with it and without it)."""
    from localize.formats import wrap_angle
    from localize.swapf.localizer import OnlineLocalizer

    gt, tel, frames = _flight(smap, n=2)
    share = {}
    for comp in (False, True):
        cfg = from_dict(LocalizeConfig, dict(_raw(), use_compass=comp, compass_sigma_deg=5.0))
        ol = OnlineLocalizer(smap, CAM, cfg, 0, has_alt=True)
        ol.step(frames[0][1], 0.0, tel.vx[0], tel.vy[0], tel.yaw_rate[0], alt=tel.alt[0],
                yaw=gt.yaw[0] if comp else None)
        p = ol.localizer.pf.particles
        err = np.degrees(np.abs(wrap_angle(p.states[:, 3] - gt.yaw[0])))
        share[comp] = float(np.sum(p.weights * (err < 15)))
    assert share[True] > 0.8 and share[True] > share[False] + 0.3, share


def test_compass_without_a_yaw_column_is_a_clear_error(smap):
    gt, tel, frames = _flight(smap, n=2)
    assert tel.yaw is None
    with pytest.raises(ValueError, match="use_compass: true, but the telemetry has no yaw column"):
        localize_flight(smap, CAM, frames, tel, from_dict(LocalizeConfig, {**_raw(), "use_compass": True}), seed=0)


def test_init_margin_must_fit_the_map(smap):
    with pytest.raises(ValueError, match="init.margin_m: got 400.0 m, expected less than half"):
        Localizer(smap, CAM, _cfg(init={"margin_m": 400.0}), np.random.default_rng(0))


def test_class_alpha_names_are_checked_before_the_run(smap):
    from localize.schema import ConfigError

    with pytest.raises(ConfigError, match=r"observation.class_alpha: unknown map class\(es\) \['roof'\]"):
        Localizer(smap, CAM, _cfg(observation={"class_alpha": {"roof": 2.0}}), np.random.default_rng(0))


def test_a_new_likelihood_width_restarts_the_recovery_averages(smap):
    """AMCL's w_slow / w_fast compare likelihoods on one scale: sharpening sigma must not read as lost."""
    loc = Localizer(smap, CAM, _cfg(filter={"recovery": True}), np.random.default_rng(0))
    loc.pf.log_w_slow, loc.pf.log_w_fast = -5.0, -6.0
    loc.adapt_likelihood(None)  # already at sigma_max: unchanged, the averages stay
    assert (loc.pf.log_w_slow, loc.pf.log_w_fast) == (-5.0, -6.0)
    assert loc.adapt_likelihood(8.0) == 8.0
    assert loc.pf.log_w_slow is None and loc.pf.log_w_fast is None


def test_relocalization_restarts_the_recovery_averages(smap):
    """relocalize broadens the likelihood (sigma_max), a new width: AMCL's averages start again there
    too, not only on the next frame's adapt (which then sees no change)."""
    gt, tel, frames = _flight(smap, n=1)
    loc = Localizer(smap, CAM, _cfg(filter={"recovery": True}), np.random.default_rng(0))
    obs = loc.start(frames[0][1], 150.0)
    assert loc.adapt_likelihood(6.0) == 6.0  # sharp, as for a compact cloud
    loc.pf.log_w_slow, loc.pf.log_w_fast = -2.5, -2.6
    loc.relocalize(obs)
    assert loc.sensor.sigma == loc.cfg.sensor.sigma_max_m
    assert loc.pf.log_w_slow is None and loc.pf.log_w_fast is None


def test_unknown_altitude_and_mostly_unknown_frames_run(smap):
    """No alt column and frames mostly unknown (255: e.g. water on a map without it): no ring matches at
    any altitude layer, so the yaw search's places are uniform; their altitudes then come from the
    layers (was: None, a TypeError at the first reseed)."""
    from localize.taxonomy import IGNORE

    gt, tel, frames = _flight(smap, n=6)
    tel = Telemetry(tel.frame, tel.t, tel.vx, tel.vy, tel.yaw_rate)  # no alt column
    rng = np.random.default_rng(1)
    for _, lab in frames:
        lab[rng.random(lab.shape) < 0.75] = IGNORE
    cfg = _cfg(filter={"n_particles": 1000}, observation={"n_samples": 256})
    loc = Localizer(smap, CAM, cfg, np.random.default_rng(0), has_alt=False)
    obs = loc.start(frames[0][1], None)
    poses = loc.searched_poses(obs, np.random.default_rng(2), 200, 16)
    assert poses.dtype == np.float64 and np.isfinite(poses).all()
    assert ((poses[:, 2] >= cfg.motion.alt_min) & (poses[:, 2] <= cfg.motion.alt_max)).all()
    res = localize_flight(smap, CAM, frames, tel, cfg, seed=0)
    assert np.isfinite(res.trajectory.alt).all() and len(res.records) == 6


def test_ring_positions_cover_the_cells_as_fitted():
    """A map that is not a whole number of grid_m cells: fit rounds to whole cells (here 4.008 m), and
    positions drawn in the last column lie in that column's true extent (was: at grid_m spacing, up to
    half a cell short)."""
    lab = np.zeros((1002, 1002), np.uint8)
    idx = RingIndex.fit(SemanticMap(lab, 1.0, ("a", "b")), 4.0, (0, 12, 30))
    assert idx.desc.shape[2:] == (250, 250) and idx.cell_m == pytest.approx((4.008, 4.008))
    score = np.full((250, 250), np.inf, np.float32)
    score[:, -1] = 0.0  # the best cells: the last column
    xy = idx.sample(5000, score, np.random.default_rng(0), top_fraction=1 / 250)
    assert xy[:, 0].min() >= 249 * 4.008 - 1e-9 and xy[:, 0].max() > 1001.0


def test_sensor_and_init_names_are_checked_in_python_too():
    from localize.schema import ConfigError
    from localize.swapf.config import InitConfig
    from localize.swapf.sensor import SemanticSensorConfig

    with pytest.raises(ConfigError, match="sensor.likelihood / sensor.kernel: got 'gausian'"):
        SemanticSensorConfig(likelihood="gausian").validate()
    with pytest.raises(ConfigError, match="init.mode: got 'ring'"):
        InitConfig(mode="ring").validate()


def test_a_partial_mapping_overrides_only_its_entries():
    from localize.schema import load_config
    from localize.taxonomy import DEFAULT_UAV_TO_MAP

    cfg = load_config(LocalizeConfig, None, ["mapping.vehicle=null"])
    assert cfg.mapping == {**DEFAULT_UAV_TO_MAP, "vehicle": None}
    assert from_dict(LocalizeConfig, {"mapping": {"water": None}}).mapping["roof"] == DEFAULT_UAV_TO_MAP["roof"]
    mine = {"water": None}
    assert LocalizeConfig(mapping=mine).mapping["roof"] == DEFAULT_UAV_TO_MAP["roof"]
    assert mine == {"water": None}  # the caller's dict is left as it was (it was filled with the defaults)


@pytest.mark.parametrize("over, match", [
    ({"filter": {"kld_bin_xy": 0.0}}, "filter.kld_bin_xy: got 0.0, expected a positive bin size"),
    ({"sensor": {"out_of_map_cost": -1.0}}, "sensor.out_of_map_cost: got -1.0, expected null or >= 0"),
    ({"snapshot_frames": -1}, "snapshot_frames / snapshot_particles: got -1 / 400"),
    ({"init": {"focus": 1.5}}, "init.focus: got 1.5, expected [0, 1]"),
    ({"init": {"focus_fraction": 0.0}}, "init.focus_fraction: got 0.0, expected (0, 1]"),
    ({"convergence": {"window_min_frames": 9}}, "convergence.window_min_frames: got 9, expected 1 to window_frames (8)"),
    ({"convergence": {"window_frames": -1}}, "convergence.window_frames / window_refine: got -1 / 32, expected >= 0"),
    ({"convergence": {"reseed_search_fraction": 1.5}}, "convergence.reseed_search_fraction: got 1.5, expected [0, 1]"),
    ({"convergence": {"reseed_search_best": 0}}, "reseed_search_best: got 200 / 0, expected >= 0 / >= 1"),
    # at 0 any compact cluster would be confirmed; a negative drop would count every frame as one
    ({"convergence": {"evidence_min_nats": 0.0}}, "convergence.evidence_min_nats: got 0.0, expected > 0"),
    ({"convergence": {"window_min_nats": -1.0}}, "convergence.window_min_nats: got -1.0, expected > 0"),
    ({"convergence": {"lost_fit_drop_nats": -5.0}}, "convergence.lost_fit_drop_nats: got -5.0, expected > 0"),
    ({"convergence": {"window_evidence_nats": -1.0}}, "convergence.window_evidence_nats: got -1.0, expected >= 0"),
])
def test_values_that_would_break_later_are_config_errors(over, match):
    from localize.schema import ConfigError

    with pytest.raises(ConfigError, match=re.escape(match)):
        from_dict(LocalizeConfig, over)


def test_localize_writes_geojson_for_a_georeferenced_map(tmp_path, smap):
    import json

    pytest.importorskip("pyproj")

    from localize.formats import write_map

    gt, tel, frames = _flight(smap, n=4)
    geo = SemanticMap(smap.labels, smap.meters_per_pixel, smap.classes, "EPSG:32640",
                      (300000.0, smap.meters_per_pixel, 0.0, 2780000.0, 0.0, -smap.meters_per_pixel))
    d = tmp_path / "geo"
    _write_flight(d, smap, frames, tel, gt)
    write_map(d / "map.png", geo)
    from localize.swapf.files import localize_from_files

    s = localize_from_files(d / "map.png", d / "labels", d / "telemetry.csv", d / "camera.yaml", tmp_path / "out",
                            _cfg(), gt_path=d / "gt.csv", progress=False, plots=False)
    gj = json.loads((tmp_path / "out" / "poses.geojson").read_text())
    assert s["geojson"] and gj["type"] == "FeatureCollection"
    lon, lat = gj["features"][1]["geometry"]["coordinates"]
    from pyproj import Transformer

    from localize.formats import read_poses

    first = read_poses(tmp_path / "out" / "poses.csv")
    want = Transformer.from_crs("EPSG:32640", "EPSG:4326", always_xy=True).transform(300000.0 + first.x[0], 2780000.0 - first.y[0])
    assert (lon, lat) == pytest.approx(want, abs=1e-9)  # the first frame's estimate, in UTM 40N near Dubai
    s2 = localize_from_files(d / "map.png", d / "labels", d / "telemetry.csv", d / "camera.yaml", tmp_path / "out2",
                             _cfg(), progress=False, plots=False, geojson=False)
    assert "geojson" not in s2 and not (tmp_path / "out2" / "poses.geojson").exists()  # not asked for


def test_reliability_alpha_is_the_range_of_the_mixture_cost():
    """A sample right with probability p costs -log(p e^-c + (1 - p) e^-floor): its coefficient is that
    cost's range over c in [0, floor], relative to the floor's."""
    from localize.swapf.observation import reliability_alpha

    for p, floor in ((0.9, 4.0), (0.5, 2.5), (0.1, 4.0)):
        cost = lambda c: -np.log(p * np.exp(-c) + (1 - p) * np.exp(-floor))  # noqa: E731
        assert reliability_alpha(p, floor) == pytest.approx((cost(floor) - cost(0.0)) / floor)
    assert reliability_alpha(1.0, 4.0) == 1.0 and reliability_alpha(0.0, 4.0) == pytest.approx(0.0)
    assert reliability_alpha(0.3, 4.0) < reliability_alpha(0.6, 4.0) < reliability_alpha(0.9, 4.0)
    with pytest.raises(ValueError, match="probability"):
        reliability_alpha(1.5, 4.0)


def test_precision_from_a_confusion_matrix_through_the_mapping(tmp_path):
    """roof and wall both map to building; water is dropped (no such map class): a true water pixel
    predicted as vegetation is a wrong vegetation prediction."""
    from localize.swapf.observation import precision_from_confusion, read_confusion

    p = tmp_path / "confusion.csv"
    p.write_text("truth\\pred,roof,wall,ground,vegetation,water\n"
                 "roof,60,10,30,0,0\nwall,20,10,0,0,0\nground,10,0,80,10,0\n"
                 "vegetation,0,0,0,30,0\nwater,0,0,0,30,50\n")
    names, cm = read_confusion(p)
    assert names == ["roof", "wall", "ground", "vegetation", "water"] and cm.sum() == 340
    mapping = {"roof": "building", "wall": "building", "ground": "ground", "vegetation": "vegetation", "water": None}
    classes = ("building", "ground", "road", "vegetation")
    got = precision_from_confusion(names, cm, mapping, classes)
    assert got == pytest.approx({"building": 100 / 110, "ground": 80 / 110, "vegetation": 30 / 70})  # road: never predicted
    # for the map's class shares (building 0.5, ground 0.25, road 0, vegetation 0.25 of the pixels): the rows
    # scaled to them (roof + wall 130 -> 170, ground 100 -> 85, vegetation 30 -> 85 pixels), water's dropped
    prior = np.array([0.5, 0.25, 0.0, 0.25])
    got = precision_from_confusion(names, cm, mapping, classes, prior=prior)
    b, g, v = 340 * 0.5 / 130, 340 * 0.25 / 100, 340 * 0.25 / 30
    assert got == pytest.approx({"building": 100 * b / (100 * b + 10 * g), "ground": 80 * g / (30 * b + 80 * g),
                                 "vegetation": 30 * v / (10 * g + 30 * v)})
    assert got["vegetation"] > 30 / 70  # water, the validation's, no longer counts against it
    assert precision_from_confusion(names, cm, mapping, classes, prior=np.array([0.0, 1.0, 0.0, 0.0]))["ground"] == 1.0


def test_the_confusion_prior_is_the_maps_class_shares_unless_validation(smap, tmp_path):
    """observation.confusion_prior: ``map`` (default) computes the precision for the map's pixel shares;
    ``validation`` for the confusion's own rows; anything else is a config error."""
    from localize.schema import ConfigError
    from localize.swapf.config import LocalizeConfig
    from localize.swapf.localizer import check_setup
    from localize.swapf.observation import precision_from_confusion, read_confusion
    from localize.taxonomy import IGNORE, mapping_lut

    p = tmp_path / "confusion.csv"
    write_confusion(p, 0.7)
    names, cm = read_confusion(p)
    cfg = from_dict(LocalizeConfig, {"observation": {"confusion": str(p)}})
    _, rel_map, _ = check_setup(smap, cfg)
    _, rel_val, _ = check_setup(smap, from_dict(LocalizeConfig, {"observation": {"confusion": str(p),
                                                                                 "confusion_prior": "validation"}}))
    lut = mapping_lut(cfg.uav_classes, smap.classes, cfg.mapping)
    resolved = {n: (smap.classes[lut[i]] if lut[i] != IGNORE else None) for i, n in enumerate(cfg.uav_classes)}
    shares = np.bincount(smap.labels.ravel(), minlength=len(smap.classes))[:len(smap.classes)] / smap.labels.size
    assert rel_val == pytest.approx(precision_from_confusion(names, cm, resolved, smap.classes))
    assert rel_map == pytest.approx(precision_from_confusion(names, cm, resolved, smap.classes, prior=shares))
    assert rel_map != pytest.approx(rel_val)
    with pytest.raises(ConfigError, match="observation.confusion_prior: got 'flight', expected 'map' or 'validation'"):
        from_dict(LocalizeConfig, {"observation": {"confusion_prior": "flight"}})


@pytest.mark.parametrize("text, match", [
    ("", "empty"),
    ("truth\\pred,a,b\nb,1,2\na,3,4\n", r"rows \['b', 'a'\], expected the header's classes"),
    ("truth\\pred,a,b\na,1,x\nb,3,4\n", "not a number"),
    ("truth\\pred,a,b\na,1,-2\nb,3,4\n", "non-negative"),
])
def test_a_bad_confusion_file_is_a_clear_error(tmp_path, text, match):
    from localize.swapf.observation import read_confusion

    p = tmp_path / "confusion.csv"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as e:
        read_confusion(p)
    assert str(p) in str(e.value)


def test_class_coefficients_scale_a_frame_and_are_not_normalized_away(smap):
    """Every class at coefficient 0.5: the same samples, half the log-likelihood (a frame of unreliable
    labels says less); one class at 0: its samples carry no weight."""
    lut = mapping_lut(UAV_CLASSES, smap.classes, DEFAULT_UAV_TO_MAP)
    lab = render(smap, CAM, (350.0, 250.0, 150.0, 0.3))
    half = {c: 0.5 for c in smap.classes}
    o1 = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(), np.random.default_rng(0))
    o2 = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(class_alpha=half), np.random.default_rng(0),
                          smap.classes)
    assert np.array_equal(o1.cls, o2.cls) and o2.w.sum() == pytest.approx(0.5)
    sensor = _sensor(smap)
    states = np.array([[350.0, 250.0, 150.0, 0.3], [380.0, 240.0, 150.0, 1.0]])
    assert sensor.log_likelihood(states, o2) == pytest.approx(0.5 * sensor.log_likelihood(states, o1), rel=1e-5)
    c0 = smap.classes[int(np.bincount(o1.cls).argmax())]
    o3 = make_observation(lab, lut, len(smap.classes), CAM, ObservationConfig(class_alpha={c0: 0.0}),
                          np.random.default_rng(0), smap.classes)
    assert o3.w[o3.cls == smap.classes.index(c0)].sum() == 0 and 0 < o3.w.sum() < 1


def test_the_localizer_weighs_classes_by_the_segmenter_confusion(smap, tmp_path):
    """observation.confusion: each map class's coefficient from the UAV segmenter's precision (the
    default mapping, floor 4); the result records both."""
    from localize.swapf.observation import reliability_alpha

    p = tmp_path / "confusion.csv"
    write_confusion(p, 0.9)
    loc = Localizer(smap, CAM, _cfg(observation={"confusion": str(p)}), np.random.default_rng(0))
    assert set(loc.reliability) <= set(smap.classes) and loc.reliability
    for c, rel in loc.reliability.items():  # for the map's class shares: 0 for water, which it lacks
        assert 0 <= rel < 1 and loc.alpha[smap.classes.index(c)] == pytest.approx(reliability_alpha(rel, 4.0))
    assert loc.reliability["water"] == 0.0 and loc.reliability["building"] > 0.5
    with pytest.raises(ConfigError, match=r"class_reliability and observation\.confusion: got both, expected one"):
        _cfg(observation={"confusion": str(p), "class_reliability": {"road": 0.5}}).validate()
    with pytest.raises(ConfigError, match=r"observation\.confusion: cannot read .*nope\.csv"):
        Localizer(smap, CAM, _cfg(observation={"confusion": str(tmp_path / "nope.csv")}), np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"class_reliability.road: got 1.5"):
        _cfg(observation={"class_reliability": {"road": 1.5}}).validate()


def test_relocalized_update_is_not_converged():
    from localize.estimate import Estimate
    from localize.swapf.config import ConvergenceConfig
    from localize.swapf.convergence import ConvergenceMonitor
    loc = _FakeLocalizer()
    mon = ConvergenceMonitor(loc, ConvergenceConfig(), np.random.default_rng(0))
    e = Estimate(np.zeros(4), np.eye(4), 1.0, 1.0, 1, True)
    for _ in range(12):
        mon.update(e, "frame")
    loc.fit, loc.margin = -100.0, -150.0
    mon.update(e, "frame")
    conv, _ = mon.update(e, "frame")
    assert loc.relocalized == 1
    assert not conv and not mon.confident and mon.fit_ref is None


def test_sensor_reverse_cost_uses_its_weight_and_sigma():
    from scene import block_map
    from localize.swapf.kernels import Reverse, cost_numpy
    smap = block_map(500, 700, seed=3, n_blocks=500)
    truth = np.array([300.0, 200.0, 200.0, -1.0])
    obs = _reverse_obs(smap, truth)
    sensor = _sensor(smap, reverse_weight=2.0)
    sensor.adapt(8.0)
    rng = np.random.default_rng(2)
    st = np.column_stack([rng.uniform(0, 700, 200), rng.uniform(0, 500, 200), rng.uniform(100, 300, 200), rng.uniform(-np.pi, np.pi, 200)])
    args = (obs.u, obs.v, obs.cls, obs.w, sensor.dmap.dist, sensor.curve, sensor.gsd_per_alt, sensor.inv_mpp, sensor.dmap.pad)
    assert sensor.sigma == 8.0  # adapt(8.0) set it; the literal scale below, not the object's own
    rev = Reverse(sensor.dmap.labels, obs.rev2, 1 / (2 * 8.0**2), sensor.cfg.floor, 2.0)
    total = sensor.cost(st, obs)
    np.testing.assert_allclose(total, cost_numpy(st, *args, rev=rev), rtol=1e-4, atol=1e-4)
    # the weight scales the reverse term linearly: weight 2 adds twice what weight 1 adds to the forward cost
    fwd = cost_numpy(st, *args)
    one = _sensor(smap, reverse_weight=1.0)
    one.adapt(8.0)
    np.testing.assert_allclose(total - fwd, 2.0 * (one.cost(st, obs) - fwd), rtol=1e-3, atol=1e-3)
    assert np.all(total - fwd > 0)


def test_focus_covers_the_best_tenth():
    from localize.swapf.descriptor import RingIndex
    idx = RingIndex(np.zeros((1, 1, 50, 80), np.float32), (0.0, 10.0), 4.0, (320.0, 200.0))
    score = np.random.default_rng(0).random((50, 80)).astype(np.float32)
    best = set(np.argsort(score, axis=None)[:40].tolist())
    xy = idx.sample(4000, score, np.random.default_rng(1), 0.1, focus=0.6, focus_fraction=0.1)
    cells = ((xy[:, 1] // 4).astype(int) * 80 + (xy[:, 0] // 4).astype(int)).tolist()
    counts = np.bincount(cells, minlength=50 * 80)
    assert len({c for c in cells if c in best}) == 40 and counts.max() < 0.03 * len(cells)  # spread, not one cell


def test_central_init_draws_on_the_central_class():
    from localize.formats import Camera
    from localize.schema import load_config
    from localize.swapf.config import LocalizeConfig
    from localize.swapf.localizer import Localizer
    from scene import block_map, render
    cfg = load_config(LocalizeConfig, Path(__file__).resolve().parents[1] / "configs/localize/paper_fixed-alt.yaml")
    smap = block_map(200, 300, seed=0, n_blocks=50)
    cam = Camera(64, 64, 60.0)
    loc = Localizer(smap, cam, cfg, np.random.default_rng(0), has_alt=False)
    obs = loc.start(render(smap, cam, (150.0, 100.0, 200.0, 0.5)), None)
    p = loc.sample_poses(2000, np.random.default_rng(1), obs)
    cls = smap.labels[(p[:, 1] / smap.meters_per_pixel).astype(int), (p[:, 0] / smap.meters_per_pixel).astype(int)]
    share = np.mean(cls == obs.central_class)
    frac = np.mean(smap.labels == obs.central_class)
    assert share >= cfg.init.semantic_fraction + (1 - cfg.init.semantic_fraction) * frac - 0.05 and share > frac + 0.1


def test_the_summary_says_when_the_filter_converged_without_ground_truth(tmp_path, smap):
    """A real flight has no gt.csv: the convergence frame is the filter's own claim, reported all the same."""
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=12)
    args = _write_flight(tmp_path, smap, frames, tel)
    s = localize_from_files(*args, tmp_path / "out", _cfg(), progress=False, plots=False)
    with_gt = localize_from_files(*_write_flight(tmp_path / "g", smap, frames, tel, gt), tmp_path / "out_gt", _cfg(),
                                  gt_path=tmp_path / "g" / "gt.csv", progress=False, plots=False)
    assert s["convergence_frame"] is not None and s["convergence_frame"] == with_gt["convergence_frame"]


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc (a folder nothing can be made in)")
def test_an_output_folder_that_cannot_be_made_is_an_error_before_the_run(tmp_path, smap, monkeypatch):
    """--out where no folder can be made ran the whole flight first, then failed with a bare errno."""
    import localize.swapf.files as files
    from localize.formats import FormatError
    from localize.swapf.files import localize_from_files

    gt, tel, frames = _flight(smap, n=4)
    d = tmp_path / "f"
    _write_flight(d, smap, frames, tel, gt)
    monkeypatch.setattr(files, "localize_flight", lambda *a, **k: pytest.fail("ran before the output check"))
    with pytest.raises(FormatError, match=r"/proc/swapf_no_such/out: cannot create the output folder"):
        localize_from_files(d / "map.png", d / "labels", d / "telemetry.csv", d / "camera.yaml",
                            Path("/proc/swapf_no_such/out"), _cfg(), progress=False, plots=False)


def test_yaw_bins_put_plus_and_minus_pi_in_one_bin_and_reliability_alone_weighs_samples():
    """np.round's halves-to-even put yaw +pi and -pi (one heading) in different bins when the bin count is
    odd; make_observation ignored class_reliability unless class_alpha was also set (review findings)."""
    from localize.swapf.kernels import pose_terms
    from localize.swapf.observation import ObservationConfig, make_observation

    states = np.array([[10.0, 10.0, 100.0, np.pi], [10.0, 10.0, 100.0, -np.pi]])
    for bins in (7, 100, 101):
        _, _, a, b = pose_terms(states, 0.002, 1.0, 0, bins)
        np.testing.assert_allclose(a[0], a[1], atol=1e-6)
        np.testing.assert_allclose(b[0], b[1], atol=1e-6)
    lab = np.zeros((CAM.height, CAM.width), np.uint8)
    lab[:, : CAM.width // 2] = UAV_CLASSES.index("road")
    lut = mapping_lut(UAV_CLASSES, ("building", "ground", "road", "vegetation"), DEFAULT_UAV_TO_MAP)
    cfg = ObservationConfig(n_samples=256, class_reliability={"road": 0.0})
    obs = make_observation(lab, lut, 4, CAM, cfg, np.random.default_rng(0), ("building", "ground", "road", "vegetation"))
    assert obs is not None and obs.w[obs.cls == 2].sum() == 0 and obs.w[obs.cls != 2].sum() > 0


def test_ring_descriptors_leave_out_map_classes_no_frame_class_maps_to():
    """A map class the mapping drops (water -> null) is unknown on the frame, but counted as known on the
    map: the map's ring fractions of the other classes were scaled down (ground 0.81 against the frame's
    1.0 on a shore) and the true cell ranked far down. With the frame's classes only, both sides agree."""
    labels = np.zeros((200, 200), np.uint8)  # ground
    labels[:, :70] = 2  # water on the left
    smap = SemanticMap(labels, 1.0, ("ground", "building", "water"))
    full = RingIndex.fit(smap, 4.0, (0, 12, 30))
    shown = RingIndex.fit(smap, 4.0, (0, 12, 30), classes=np.array([True, True, False]))
    r, c = 25, 20  # a cell 10 m right of the shore: its outer ring reaches over the water
    assert full.desc[1, 0, r, c] < 0.95
    assert shown.desc[1, 0, r, c] == pytest.approx(1.0, abs=1e-3)  # all the ring's shown pixels are ground


def test_settings_that_leave_the_frames_nothing_to_say_are_refused_or_said(smap):
    """From a review of the schemas: 1 to 35 yaw bins (1 threw the heading away), a mapping or coefficients
    under which no class counts (every frame predict-only, without a word), and a distance cap under one
    sigma (every distance capped) were accepted silently."""
    import warnings

    from localize.swapf.localizer import check_setup

    for bins in (1, 4, 35):
        with pytest.raises(ConfigError, match=r"sensor.yaw_bins: got .*expected 0 \(continuous\) or at least 36"):
            from_dict(LocalizeConfig, {"sensor": {"yaw_bins": bins}})
    assert from_dict(LocalizeConfig, {"sensor": {"yaw_bins": 100}}).sensor.yaw_bins == 100
    none = from_dict(LocalizeConfig, {"observation": {"class_alpha": {c: 0.0 for c in smap.classes}}})
    with pytest.raises(ValueError, match=r"no UAV class maps to a map class whose samples weigh anything"):
        check_setup(smap, none)
    check_setup(smap, from_dict(LocalizeConfig, {}))  # the defaults count
    with pytest.warns(UserWarning, match=r"sensor.distance_cap_px: 2 px = .* under sensor.sigma_m"):
        Localizer(smap, CAM, from_dict(LocalizeConfig, {"sensor": {"distance_cap_px": 2}, "filter": {"n_particles": 50}}),
                  np.random.default_rng(0), has_alt=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Localizer(smap, CAM, from_dict(LocalizeConfig, {"filter": {"n_particles": 50}}), np.random.default_rng(0),
                  has_alt=True)


def test_a_pose_off_the_map_is_not_called_converged():
    """A map narrower than the frame's footprint (a 40 m strip under a 138 m wide view): the frames see mostly
    ground the map does not show, and the estimate slid beyond the strip's edge was confirmed 20-50 m off.
    A pose whose centre is off the map is still given, but not called converged."""
    from pipelines.synth import make_city, render_flight

    city = make_city(600, 1100, seed=2)
    cam = Camera(96, 96, 60.0)
    n = 20
    t = np.arange(n, dtype=float)
    # flying south (yaw pi) at 10 m/s along x = 1020, 120 m up
    gt = Trajectory(np.arange(n), np.full(n, 1020.0), 80.0 + 10.0 * t, np.full(n, 120.0), np.full(n, np.pi), t=t)
    tel = Telemetry(np.arange(n), t, np.full(n, 10.0), np.zeros(n), np.zeros(n), np.full(n, 120.0))
    labels = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles)
    strip = SemanticMap(np.ascontiguousarray(city.map.labels[:, 1000:1040]), 1.0, city.map.classes)
    cfg = LocalizeConfig()
    cfg.filter.n_particles = 1000
    off_seen = False
    for seed in (0, 1):
        tr = localize_flight(strip, cam, zip(tel.frame, labels), tel, cfg, seed=seed).trajectory
        off = (tr.x < 0) | (tr.x > 40) | (tr.y < 0) | (tr.y > 600)
        off_seen |= bool(off.any())
        assert np.isfinite(tr.x).all() and not (tr.converged & off).any()
    assert off_seen  # the rule was put to the test


def test_an_altitude_estimate_stuck_at_a_bound_of_its_range_warns():
    """No alt column: the particles stay in motion.alt_min-alt_max, so a flight below the range (60 m under
    100-600 m) is matched at 100 m, at the wrong scale, and was confirmed at wrong places without a word."""
    import dataclasses
    import warnings

    from pipelines.synth import make_city, make_flight, render_flight

    cam = Camera(96, 96, 60.0)
    city = make_city(400, 400, seed=0)
    cfg = LocalizeConfig()
    cfg.filter.n_particles = 1000
    for alt, warned in ((60.0, True), (150.0, False)):
        gt, tel = make_flight(city.map, 20, seed=0, altitude=alt, camera=cam)
        labels = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            res = localize_flight(city.map, cam, zip(tel.frame, labels), dataclasses.replace(tel, alt=None), cfg, seed=0)
        said = [str(x.message) for x in w if "motion.alt_min (100 m)" in str(x.message)]
        assert res.trajectory.converged.sum() >= 5
        assert len(said) == int(warned), [str(x.message) for x in w]
        assert not warned or "may be outside that range" in said[0]


def test_an_altitude_at_or_below_the_ground_is_refused_by_the_api(smap):
    from localize.swapf.localizer import OnlineLocalizer

    online = OnlineLocalizer(smap, CAM, _cfg(), seed=0, has_alt=True)
    lab = _flight(smap, n=2)[2][0][1]
    for alt in (0.0, -50.0):
        with pytest.raises(ValueError, match=r"frame 0: alt = .*expected a positive altitude above ground"):
            online.step(lab, 0.0, 8.0, 0.0, 0.0, alt=alt)


def test_telemetry_built_in_code_is_checked_like_a_file(smap):
    """localize_flight's Telemetry: columns of different lengths were an IndexError, a frame number of 2.7 was
    taken as 2 (pairing labels with the wrong row), a frame twice was blamed on the label frames."""
    import dataclasses

    gt, tel, frames = _flight(smap, n=6)
    cases = [(dataclasses.replace(tel, vx=tel.vx[:5]), r"telemetry: vx has shape \(5,\), expected \(6,\)"),
             (dataclasses.replace(tel, frame=np.array([0, 1, 2.7, 3, 4, 5])), r"row 2, frame 2.7: expected whole frame"),
             (dataclasses.replace(tel, frame=np.array([0, 1, 2, 2, 4, 5])), r"row 3, frame 2 after frame 2: expected each"),
             (dataclasses.replace(tel, alt=np.zeros(6)), r"row 0, alt 0.0: expected a positive altitude"),
             # unsigned frame numbers: np.diff wraps, so decreasing ones passed as increasing
             (dataclasses.replace(tel, frame=np.array([0, 1, 3, 2, 4, 5], np.uint32)), r"row 3, frame 2 after frame 3")]
    for bad, msg in cases:
        with pytest.raises(ValueError, match=msg):
            localize_flight(smap, CAM, frames, bad, _cfg(), seed=0)
