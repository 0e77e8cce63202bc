"""The filter core: resampling, log-weights, tempering, population schedules, recovery, estimation."""

import numpy as np
import pytest

from localize.estimate import EstimatorConfig, estimate_pose, weighted_stats, weighted_stats_numpy
from localize.filter import FilterConfig, ParticleFilter, kld_limit, temper
from localize.motion import Control, MotionConfig, MotionModel
from localize.particles import ess, logsumexp, normalize_log_weights
from localize.resample import RESAMPLERS
from localize.schema import ConfigError


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_resampling_is_unbiased(name):
    """E[copies of i] = n w_i, checked over many seeds within a few standard errors."""
    w = np.array([0.5, 0.25, 0.125, 0.0625, 0.0625])
    n, seeds = 40, 3000
    counts = np.zeros((seeds, w.size))
    for s in range(seeds):
        idx = RESAMPLERS[name](w, n, np.random.default_rng(s))
        assert idx.size == n and idx.min() >= 0 and idx.max() < w.size
        counts[s] = np.bincount(idx, minlength=w.size)
    mean = counts.mean(0)
    # within 5 of this scheme's own standard errors (the multinomial's, several times larger for the
    # low-variance schemes, let a 1.4 % bias pass: review finding); a copy count that never varies must be exact
    se = counts.std(0, ddof=1) / np.sqrt(seeds)
    assert np.all(np.abs(mean - n * w) <= 5 * se + 1e-9), (name, mean, n * w)


@pytest.mark.parametrize("name", ["systematic", "stratified"])
def test_one_offset_resampling_is_exactly_unbiased(name):
    """Systematic resampling draws one offset u: E[copies] integrated over u on a fine grid is n w to
    the grid's precision (no sampling noise to hide a bias in). Stratified with one u in every stratum:
    each stratum's draw is still uniform, so the same integral is its expectation too."""
    w = np.array([0.5, 0.25, 0.125, 0.0625, 0.0625])
    n = 40

    class Fixed:  # a "generator" whose every draw is u
        def __init__(self, u):
            self.u = u

        def random(self, size=None):
            return self.u if size is None else np.full(size, self.u)

    grid = (np.arange(4000) + 0.5) / 4000
    mean = np.mean([np.bincount(RESAMPLERS[name](w, n, Fixed(u)), minlength=w.size) for u in grid], axis=0)
    assert np.allclose(mean, n * w, atol=2e-3), (name, mean, n * w)


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_resampling_never_picks_a_zero_weight(name):
    """Zero weights anywhere (first, middle, last: the cumulative-sum edges) are never drawn."""
    w = np.array([0.0, 0.3, 0.0, 0.0, 0.7, 0.0])
    for s in range(300):
        idx = RESAMPLERS[name](w, 25, np.random.default_rng(s))
        assert set(np.unique(idx).tolist()) <= {1, 4}, (name, s, np.unique(idx))


def test_systematic_has_low_variance():
    w = np.full(10, 0.1)
    idx = RESAMPLERS["systematic"](w, 10, np.random.default_rng(0))
    assert np.array_equal(np.bincount(idx, minlength=10), np.ones(10))


def test_ess_edge_cases():
    n = 100
    assert ess(np.full(n, -np.log(n))) == pytest.approx(n)
    one = np.full(n, -np.inf)
    one[3] = 0.0
    assert ess(one) == pytest.approx(1.0)
    lw, _ = normalize_log_weights(np.random.default_rng(0).normal(0, 3, n))
    assert ess(lw) == pytest.approx(1 / np.sum(np.exp(lw) ** 2), rel=1e-12)
    assert ess(lw + 700.0) == pytest.approx(ess(lw), rel=1e-12)  # unnormalized, no overflow
    assert np.isnan(ess(np.full(n, -np.inf))) and np.isnan(ess(np.array([0.0, np.nan])))
    assert logsumexp(np.array([-np.inf, -np.inf])) == -np.inf


def test_normalize_nan_and_zero_weights_reset_to_uniform():
    lw, degenerate = normalize_log_weights(np.full(5, -np.inf))
    assert degenerate and np.allclose(np.exp(lw), 0.2)
    lw, degenerate = normalize_log_weights(np.full(5, np.nan))
    assert degenerate and np.allclose(np.exp(lw), 0.2)
    lw, degenerate = normalize_log_weights(np.array([np.nan, 0.0, -1.0, -np.inf]))
    assert not degenerate and np.isclose(np.exp(lw).sum(), 1) and lw[0] == -np.inf
    # huge log-likelihoods do not overflow
    lw, degenerate = normalize_log_weights(np.array([1e6, 1e6 - 1.0]))
    assert not degenerate and np.isclose(np.exp(lw).sum(), 1)


def test_tempering_keeps_ess():
    rng = np.random.default_rng(0)
    lw = np.full(1000, -np.log(1000))
    ll = -200.0 * rng.random(1000)  # very peaked
    b = temper(lw, ll, 0.3)
    assert 0 < b < 1
    assert ess(lw + b * ll) >= 0.3 * 1000  # exactly: a slack admitted the bracket's upper end (review finding)
    assert ess(lw + b * (1 + 2e-3) * ll) < 0.3 * 1000  # the largest such beta, to the bisection's rtol
    assert temper(lw, np.zeros(1000), 0.3) == 1.0


def test_kld_limit_matches_fox_by_hand():
    """Fox 2003: n = (k-1)/(2 eps) (1 - 2/(9(k-1)) + sqrt(2/(9(k-1))) z)^3, worked by hand:
    k = 10: 90 x 1.340806^3 = 216.9 -> 217; k = 100: 990 x 1.107956^3 = 1346.5 -> 1347."""
    assert kld_limit(1, 0.05, 2.326) == 1
    assert kld_limit(10, 0.05, 2.326) == 217
    assert kld_limit(100, 0.05, 2.326) == 1347


class _Gauss:
    """Pose measurement (planar states x, y, yaw): noise sigma on x, y and 0.1 rad on yaw."""

    def __init__(self, sigma):
        self.sigma = sigma

    def log_likelihood(self, states, z):
        ll = -0.5 * ((states[:, 0] - z[0]) ** 2 + (states[:, 1] - z[1]) ** 2) / self.sigma**2
        return ll + (np.cos(states[:, 2] - z[2]) - 1.0) / 0.1**2


def _uniform(n, rng, obs=None):
    return np.column_stack([rng.uniform(0, 100, (n, 2)), rng.uniform(-np.pi, np.pi, n)])


def _pf(seed=0, **kw):
    cfg = FilterConfig(n_particles=2000, estimator=EstimatorConfig(eps_m=5.0, converge_spread_m=3.0), **kw)
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(MotionModel(MotionConfig(sigma_v=0.2, sigma_xy_walk=0.2)), {"gps": _Gauss(2.0)}, cfg, rng,
                        angle_dim=2, sampler=_uniform)
    pf.initialize(_uniform(2000, rng))
    return pf


def _run(pf, truth, steps):
    """The vehicle drives +x at 1 m/s (yaw 90 deg); the sensor sees its pose."""
    out = []
    for k in range(steps):
        truth = truth + np.array([1.0, 0.0])
        r = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (truth[0], truth[1], np.pi / 2)})
        out.append((r, truth.copy()))
    return out


def test_filter_tracks_and_converges():
    pf = _pf()
    res = _run(pf, np.array([20.0, 50.0]), 15)
    r, truth = res[-1]
    assert r.estimate.converged
    assert np.hypot(*(r.estimate.mean[:2] - truth)) < 2.0
    # every step's estimate follows that step's weights: from the uniform cloud, the first is already near
    # (2.8 m; one from the weights before the update is 22 m off, and the last step alone cannot tell)
    errors = [np.hypot(*(r.estimate.mean[:2] - t)) for r, t in res]
    assert errors[0] < 5.0 and max(errors) < 5.0


def test_same_seed_same_trajectory():
    a = [r.estimate.mean for r, _ in _run(_pf(seed=3), np.array([20.0, 50.0]), 5)]
    b = [r.estimate.mean for r, _ in _run(_pf(seed=3), np.array([20.0, 50.0]), 5)]
    c = [r.estimate.mean for r, _ in _run(_pf(seed=4), np.array([20.0, 50.0]), 5)]
    assert np.array_equal(np.array(a), np.array(b))
    assert not np.array_equal(np.array(a), np.array(c))


def test_degenerate_weights_flagged_and_recovered():
    class Zero:
        def log_likelihood(self, s, z):
            return np.full(s.shape[0], -np.inf)

    cfg = FilterConfig(n_particles=500)
    rng = np.random.default_rng(0)
    pf = ParticleFilter(MotionModel(), {"z": Zero()}, cfg, rng, angle_dim=2, sampler=_uniform)
    pf.initialize(_uniform(500, rng))
    r = pf.step(Control(0, 0, 0), 1.0, {"z": 0})
    assert r.degenerate and np.isfinite(pf.particles.log_w).all()
    # reset to uniform, then recovered: augmented MCL injects its maximum share of random poses
    assert r.injected == int(round(cfg.inject_max * 500)) > 0 and r.resampled
    lw = pf.particles.log_w
    assert np.allclose(lw, lw[0])


def test_predict_only_step():
    pf = _pf()
    before, lw = pf.particles.states.copy(), pf.particles.log_w.copy()
    r = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": None})
    assert r.predict_only and not r.resampled and r.injected == 0
    assert not np.array_equal(before, pf.particles.states)
    assert np.array_equal(lw, pf.particles.log_w)  # no measurement: the weights are left alone


def test_decay_population():
    pf = _pf(population="decay", n_min=500, decay=0.8, recovery=False, ess_threshold=1.0)
    sizes = [r.n_particles for r, _ in _run(pf, np.array([20.0, 50.0]), 12)]
    assert sizes[0] == 1600 and sizes[1] == 1280 and sizes[-1] == 500


def test_kld_population_shrinks_when_converged():
    pf = _pf(population="kld", n_min=100, recovery=False, ess_threshold=1.0, kld_bin_xy=2.0)
    sizes = [r.n_particles for r, _ in _run(pf, np.array([20.0, 50.0]), 15)]
    assert sizes[-1] < 1000 and min(sizes) >= 100


def test_kld_size_is_where_the_drawn_particles_reach_the_bound_of_their_bins():
    """KLD sampling (Fox 2003, AMCL): particles are drawn one by one until their number reaches
    max(n_min, kld_limit(k)) for the k (x, y, yaw) bins they occupy. The vectorized prefix count must stop
    where that loop stops."""
    import copy
    import math

    from localize.filter import kld_limit

    sizes = {}
    for uav in (False, True):  # planar x, y, yaw; UAV x, y, alt, yaw (altitude bins too)
        pf = _pf(population="kld", n_min=50, recovery=False, kld_bin_xy=2.0)
        rng = np.random.default_rng(4)
        xy = [rng.normal(0, 1.5, 2000), rng.normal(0, 1.5, 2000)]
        yaw = rng.uniform(-0.05, 0.05, 2000)
        states = np.column_stack(xy + [rng.uniform(185, 225, 2000), yaw] if uav else xy + [yaw])
        pf.angle_dim = 3 if uav else 2
        weights = rng.random(2000)
        weights /= weights.sum()
        cfg = pf.cfg
        pf.rng = np.random.default_rng(9)
        twin = copy.deepcopy(pf.rng)
        m, idx = pf._target_size(states, weights)
        draw = pf.resample_fn(weights, cfg.n_particles, twin)  # the same draws, in the same random order
        draw = draw[twin.permutation(draw.size)]
        bins, loop_m = set(), cfg.n_particles
        for j, i in enumerate(draw, start=1):
            s = states[i]
            key = (math.floor(s[0] / cfg.kld_bin_xy), math.floor(s[1] / cfg.kld_bin_xy),
                   math.floor(s[pf.angle_dim] / math.radians(cfg.kld_bin_yaw_deg)))
            bins.add(key + ((math.floor(s[2] / cfg.kld_bin_alt),) if uav else ()))
            if j >= max(cfg.n_min, kld_limit(len(bins), cfg.kld_err, cfg.kld_z)):
                loop_m = j
                break
        assert m == loop_m and np.array_equal(idx, draw[:m])
        assert cfg.n_min < m < cfg.n_particles  # the bound, not a clip, decided it
        sizes[uav] = m
    assert sizes[True] > sizes[False]  # the altitude's spread over 3 bins of 20 m needs more particles


def test_recovery_after_kidnapping():
    """Augmented MCL: after a jump the odometry does not see, random poses are injected and the
    filter finds the vehicle again (uniform injection, so the final refinement is slow)."""
    pf = _pf()
    _run(pf, np.array([20.0, 50.0]), 10)
    res = _run(pf, np.array([20.0, 10.0]), 30)  # kidnapped 40 m away
    err = [np.hypot(*(r.estimate.mean[:2] - t)) for r, t in res]
    assert sum(r.injected for r, _ in res) > 0
    assert err[0] > 30 and err[-1] < 8.0 and err[-1] < 0.25 * err[0]


def test_injection_resets_the_likelihood_averages():
    """As AMCL: after random poses are injected the slow and fast averages restart from the next frame's
    likelihood, so one bad stretch does not keep injecting while the cloud re-forms (no test saw a filter
    that kept them)."""
    pf = _pf()
    _run(pf, np.array([20.0, 50.0]), 10)
    truth = np.array([20.0, 10.0])  # kidnapped 40 m away
    for _ in range(30):
        truth = truth + np.array([1.0, 0.0])
        r = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (truth[0], truth[1], np.pi / 2)})
        if r.injected:
            assert pf.log_w_slow is None and pf.log_w_fast is None
            r2 = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (truth[0] + 1, truth[1], np.pi / 2)})
            # restarted on that frame's likelihood: equal, so nothing is injected right away
            assert pf.log_w_slow == pf.log_w_fast == pytest.approx(r2.log_likelihood) and r2.injected == 0
            return
    pytest.fail("nothing was injected after the kidnapping")


def test_estimate_picks_heaviest_cluster_and_circular_yaw():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.normal(10, 1, 600), rng.normal(10, 1, 600), rng.normal(np.pi - 0.05, 0.02, 600)])
    b = np.column_stack([rng.normal(80, 1, 400), rng.normal(80, 1, 400), np.zeros(400)])
    a[:, 2] = (a[:, 2] + 0.1 + np.pi) % (2 * np.pi) - np.pi  # straddles +-pi
    states = np.vstack([a, b])
    w = np.full(1000, 1e-3)
    e = estimate_pose(states, w, 2, EstimatorConfig(eps_m=5.0, converge_weight=0.55, converge_spread_m=3.0),
                      np.random.default_rng(1))
    assert e.n_clusters == 2 and abs(e.mean[0] - 10) < 0.5 and 0.55 < e.weight < 0.65 and e.converged
    assert abs(np.cos(e.mean[2] - (np.pi + 0.05))) > 0.99  # near +-pi, not the arithmetic mean ~0
    m, cov = weighted_stats(a, np.ones(600), 2)
    assert cov[2, 2] < 0.01


def test_estimate_keeps_an_elongated_cluster_apart_from_its_neighbour():
    """A 60 m strip along a road (70 % of the weight) and a blob 20 m beside it (30 %): the estimate is
    the strip alone, not a mean between the two inside the strip's bounding disc."""
    rng = np.random.default_rng(0)
    strip = np.column_stack([rng.uniform(-30, 30, 700), rng.normal(0, 1, 700), np.zeros(700)])
    blob = np.column_stack([rng.normal(0, 1, 300), rng.normal(20, 1, 300), np.zeros(300)])
    states, w = np.vstack([strip, blob]), np.full(1000, 1e-3)
    for seed in range(3):
        e = estimate_pose(states, w, 2, EstimatorConfig(), np.random.default_rng(seed))
        assert e.n_clusters == 2
        assert abs(e.mean[1]) < 1.0 and 0.65 < e.weight < 0.75, (seed, e.mean, e.weight)
        # convergence is judged on the cluster's neighbourhood, which holds the blob: a spread of 8 m
        assert e.spread_m > 6.0
    far = np.vstack([strip, blob + [0.0, 80.0, 0.0]])  # the blob 80 m away: outside the neighbourhood
    e = estimate_pose(far, w, 2, EstimatorConfig(converge_weight=0.65), np.random.default_rng(0))
    assert abs(e.mean[1]) < 1.0 and e.spread_m < 20.0 and not e.converged  # 60 m strip: spread 17 m


def test_an_unconverged_estimate_reports_the_whole_clouds_spread_about_its_pose():
    """Two modes 100 m apart (60 / 40 %), not converged: the pose is the heavier cluster's, its uncertainty
    the cloud's second moment about that pose (0.4 x 100^2 in x), not the cluster's own 1 m; a converged
    estimate keeps its cluster's covariance (plus the floor)."""
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.normal(0, 1, 600), rng.normal(0, 1, 600), np.zeros(600)])
    b = np.column_stack([rng.normal(100, 1, 400), rng.normal(0, 1, 400), np.zeros(400)])
    w = np.full(1000, 1e-3)
    e = estimate_pose(np.vstack([a, b]), w, 2, EstimatorConfig(), np.random.default_rng(0))
    assert not e.converged and abs(e.mean[0]) < 1.0
    assert e.cov[0, 0] == pytest.approx(0.4 * 100**2 + 0.6 * 1 + 0.4 * 1 + 2.0**2, rel=0.05)
    assert e.std_xy > 40.0
    c = estimate_pose(a, w[:600] / 0.6, 2, EstimatorConfig(), np.random.default_rng(0))
    assert c.converged and c.std_xy == pytest.approx(np.sqrt(1.0 + 2.0**2), rel=0.1)


@pytest.mark.parametrize("d", [3, 4])
def test_weighted_stats_numba_matches_numpy(d):
    rng = np.random.default_rng(3)
    states = rng.normal(0, 50, (3000, d))
    states[:, d - 1] = rng.normal(np.pi - 0.1, 0.3, 3000)  # yaw straddling +-pi
    states[:, d - 1] = (states[:, d - 1] + np.pi) % (2 * np.pi) - np.pi
    w = rng.random(3000) ** 4
    m1, c1 = weighted_stats(states, w, d - 1)
    m2, c2 = weighted_stats_numpy(states, w, d - 1)
    assert np.allclose(m1, m2, atol=1e-9) and np.allclose(c1, c2, atol=1e-8)


def test_motion_noise_has_the_configured_spread():
    """Per axis: velocity error (sigma_v + frac |v|) dt and walk sigma_xy_walk sqrt(dt) add in quadrature;
    yaw: sigma_yaw_rate dt and sigma_yaw_walk sqrt(dt); unknown altitude: log-normal walk."""
    cfg = MotionConfig()
    mm = MotionModel(cfg)
    n, dt, v = 200_000, 2.0, 12.0
    s = np.tile([[500.0, 500.0, 200.0, 0.3]], (n, 1))
    out = mm.propagate(s, Control(v, 0.0, 0.0), dt, np.random.default_rng(0))
    sd_xy = np.sqrt(((cfg.sigma_v + cfg.sigma_v_frac * v) * dt) ** 2 + cfg.sigma_xy_walk**2 * dt)
    assert np.allclose(out[:, :2].std(0), sd_xy, rtol=0.01)
    assert np.allclose(out[:, :2].mean(0), [500 + v * dt * np.sin(0.3), 500 - v * dt * np.cos(0.3)], atol=0.02)
    sd_yaw = np.sqrt((cfg.sigma_yaw_rate * dt) ** 2 + cfg.sigma_yaw_walk**2 * dt)
    assert np.isclose(out[:, 3].std(), sd_yaw, rtol=0.01)
    assert np.isclose(np.log(out[:, 2] / 200.0).std(), cfg.sigma_alt_walk * np.sqrt(dt), rtol=0.01)
    planar = mm.propagate(s[:, [0, 1, 3]], Control(v, 0.0, 0.0), dt, np.random.default_rng(0))
    assert planar.shape == (n, 3) and np.isclose(planar[:, 2].std(), sd_yaw, rtol=0.01)


def test_motion_model_matches_conventions():
    """Zero noise: forward motion at yaw 90 deg moves +x; noise grows with dt."""
    mm = MotionModel(MotionConfig(sigma_v=0, sigma_v_frac=0, sigma_yaw_rate=0, sigma_xy_walk=0, sigma_yaw_walk=0,
                                  sigma_alt_walk=0))
    s = np.array([[0.0, 0.0, 200.0, np.pi / 2]])
    out = mm.propagate(s, Control(10.0, 0.0, 0.1), 2.0, np.random.default_rng(0))
    assert np.allclose(out[0, :2], [20.0, 0.0]) and np.isclose(out[0, 3], np.pi / 2 + 0.2)
    out = mm.propagate(s, Control(0.0, 5.0, 0.0), 1.0, np.random.default_rng(0))  # right at yaw 90 = +y
    assert np.allclose(out[0, :2], [0.0, 5.0])
    noisy = MotionModel(MotionConfig())
    s = np.tile([[500.0, 500.0, 200.0, 0.0]], (4000, 1))
    sd1 = noisy.propagate(s, Control(10, 0, 0), 1.0, np.random.default_rng(0))[:, :2].std(0).mean()
    sd5 = noisy.propagate(s, Control(10, 0, 0), 5.0, np.random.default_rng(0))[:, :2].std(0).mean()
    assert sd5 > 3 * sd1  # a telemetry gap spreads the cloud more
    alt = noisy.propagate(s, Control(10, 0, 0, alt=250.0), 1.0, np.random.default_rng(0))[:, 2]
    assert abs(alt.mean() - 250.0) < 0.5


def test_config_errors():
    from localize.schema import ConfigError

    with pytest.raises(ConfigError, match="alpha_slow < alpha_fast"):
        FilterConfig(alpha_slow=0.5, alpha_fast=0.1).validate()
    with pytest.raises(ConfigError, match="alpha_slow < alpha_fast"):  # equal rates: the ratio never moves
        FilterConfig(alpha_slow=0.1, alpha_fast=0.1).validate()
    with pytest.raises(ConfigError, match="empty altitude range"):
        MotionConfig(alt_min=300, alt_max=300).validate()
    with pytest.raises(ConfigError, match=r"n_min: got 10000, expected 1 <= n_min <= n_particles \(5000\)"):
        FilterConfig(population="decay", n_min=10_000, n_particles=5000).validate()


def test_step_keeps_the_predicted_cloud_and_reports_the_untempered_evidence():
    """The recovery averages (AMCL's w_avg) follow the frame's likelihood itself, not its tempered power."""
    from localize.filter import logsumexp

    pf = _pf(tempering_ess=0.5, ess_threshold=0.8)
    prior = pf.particles
    seen = {}
    sensor = pf.sensors["gps"]
    original = sensor.log_likelihood
    sensor.log_likelihood = lambda st, z: seen.setdefault("ll", original(st, z))
    r = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, np.pi / 2)})
    assert r.beta < 1.0  # tempering was active
    np.testing.assert_array_equal(pf.predicted.log_w, prior.log_w)  # weights before this step's update
    assert pf.predicted.states.shape == prior.states.shape and not np.array_equal(pf.predicted.states, prior.states)
    assert r.log_likelihood == pytest.approx(logsumexp(prior.log_w + seen["ll"]))


def test_tempering_needs_a_resampling_threshold_above_it_and_keeps_learning():
    """Tempering leaves the ESS near tempering_ess x N: a threshold at or below it would never resample,
    the next frame's tempering would find no beta > 0 and the filter would ignore every later frame."""
    with pytest.raises(ConfigError, match=r"filter.ess_threshold: got 0.2, expected more than filter.tempering_ess"):
        FilterConfig(tempering_ess=0.3, ess_threshold=0.2).validate()
    pf = _pf(tempering_ess=0.3, ess_threshold=0.5, recovery=False)
    betas = [pf.step(Control(0.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, np.pi / 2)}).beta for _ in range(8)]
    assert min(betas[1:]) > 1e-3  # every frame still counts
    assert pf.estimate().std_xy < 3.0


def test_injection_below_inject_min_is_skipped_also_when_the_ess_resamples():
    pf = _pf(recovery=False, inject_min=0.05, ess_threshold=1.0)
    r = pf.step(Control(0.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, np.pi / 2)}, inject=0.02)
    assert r.resampled and r.injected == 0
    r = pf.step(Control(0.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, np.pi / 2)}, inject=0.1)
    assert r.injected == 200
    # inject_min 0 no longer means "resample every step": with the ESS rule off, nothing resamples
    pf = _pf(recovery=False, inject_min=0.0, ess_threshold=0.0)
    r = pf.step(Control(0.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, np.pi / 2)})
    assert not r.resampled


def test_names_are_checked_also_when_a_config_is_built_in_python():
    with pytest.raises(ConfigError, match="filter.population: got 'kdl'"):
        FilterConfig(population="kdl").validate()


@pytest.mark.parametrize("fresh_at, heavy", [((50.0, 50.0), True), ((80.0, 20.0), False)])
def test_weighed_injection_gives_fresh_poses_the_weight_the_frame_gives_them(fresh_at, heavy):
    """inject_weigh: the pool is (1 - w) cloud + w fresh, each weighed on the frame. Fresh poses at the
    measured pose outweigh a cloud 14 m off; fresh poses far off get almost nothing; unweighed, they hold w."""
    def sampler(n, rng, obs=None):
        return np.column_stack([np.full((n, 2), fresh_at) + rng.normal(0, 0.5, (n, 2)), np.full(n, np.pi / 2)])

    def injected_mass(weigh):
        cfg = FilterConfig(n_particles=1000, recovery=False, inject_weight=0.01, inject_weigh=weigh,
                           estimator=EstimatorConfig(eps_m=5.0, converge_spread_m=3.0))
        rng = np.random.default_rng(0)
        pf = ParticleFilter(MotionModel(MotionConfig(sigma_v=0.2, sigma_xy_walk=0.2)), {"gps": _Gauss(2.0)}, cfg,
                            rng, angle_dim=2, sampler=sampler)
        pf.initialize(np.column_stack([rng.normal(60.0, 1.0, (1000, 2)), np.full(1000, np.pi / 2)]))
        r = pf.step(Control(0.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, np.pi / 2)}, inject=0.1)
        assert r.injected == 100
        w = pf.particles.weights
        assert w.sum() == pytest.approx(1.0)
        return float(w[-100:].sum())

    assert injected_mass(False) == pytest.approx(0.01)
    m = injected_mass(True)
    assert (m > 0.99) if heavy else (m < 1e-6)


def test_a_nan_likelihood_on_a_weighed_fresh_pose_counts_as_minus_inf():
    """inject_weigh: a sensor that returns NaN for some fresh poses (e.g. off its map) must not leave NaN
    in the log-weights (the estimate and ESS would be NaN, and the next frame's tempering would ignore
    its observation)."""
    class NanLeft:
        def log_likelihood(self, states, obs):
            ll = -0.5 * ((states[:, 0] - 50.0) / 5.0) ** 2
            ll[states[:, 0] < 5.0] = np.nan
            return ll

    def sampler(n, rng, obs=None):
        return np.column_stack([rng.uniform(0, 100, (n, 2)), rng.uniform(-np.pi, np.pi, n)])

    cfg = FilterConfig(n_particles=1000, recovery=False, inject_weight=0.1, inject_weigh=True, tempering_ess=0.3)
    rng = np.random.default_rng(0)
    pf = ParticleFilter(MotionModel(), {"s": NanLeft()}, cfg, rng, angle_dim=2, sampler=sampler)
    pf.initialize(sampler(1000, rng))
    with pytest.warns(UserWarning, match="returned NaN for 51 of 1000 particles"):  # the cloud's, reported
        r = pf.step(Control(0.0, 0.0, 0.0), 1.0, {"s": 1}, inject=0.3)
    assert r.injected == 300
    assert not np.isnan(pf.particles.log_w).any()
    assert np.isfinite(pf.particles.ess) and np.all(np.isfinite(pf.estimate().mean))
    assert pf.step(Control(0.0, 0.0, 0.0), 1.0, {"s": 1}).beta > 1e-3  # the next frame is not ignored


def test_tempering_treats_nan_prior_log_weights_as_minus_inf():
    log_w = np.log(np.full(100, 0.01))
    log_w[:5] = np.nan
    ll = np.linspace(-5.0, 0.0, 100)
    assert temper(log_w, ll, 0.3) == temper(np.where(np.isnan(log_w), -np.inf, log_w), ll, 0.3) > 1e-3


def test_kld_population_follows_the_bin_count():
    from localize.filter import ParticleFilter, FilterConfig
    from localize.motion import Control, MotionModel
    pf = _pf(population="kld", n_min=100, recovery=False, ess_threshold=1.0, kld_bin_xy=2.0)
    sizes = [r.n_particles for r, _ in _run(pf, np.array([20.0, 50.0]), 15)]
    assert max(sizes) > 100  # not pinned to n_min
    class Flat:
        def log_likelihood(self, s, z):
            return np.zeros(s.shape[0])
    rng = np.random.default_rng(0)
    pf = ParticleFilter(MotionModel(), {"z": Flat()}, FilterConfig(n_particles=2000, population="kld", n_min=100,
                        recovery=False, ess_threshold=1.0, kld_bin_xy=2.0), rng, angle_dim=2, sampler=_uniform)
    pf.initialize(_uniform(2000, rng))
    assert pf.step(Control(0, 0, 0), 1.0, {"z": 0}).n_particles == 2000  # a spread cloud keeps the maximum


def test_systematic_copies_are_floor_or_ceil():
    from localize.resample import RESAMPLERS
    w = np.array([0.5, 0.25, 0.125, 0.0625, 0.0625])
    for s in range(200):
        c = np.bincount(RESAMPLERS["systematic"](w, 40 - 3, np.random.default_rng(s)), minlength=5)
        assert np.all(np.abs(c - 37 * w) < 1), (s, c)


def test_motion_refuses_states_of_another_width():
    """The jitted kernel indexes four columns unchecked: (N, 2) or (N, 1) states read and wrote out of bounds
    (different results for the same seed); only (N, 3) and (N, 4) are poses."""
    m = MotionModel()
    for shape in ((5, 2), (5, 1), (5, 5), (5,)):
        with pytest.raises(ValueError, match=r"states have shape .*expected \(N, 4\) x, y, alt, yaw .*or \(N, 3\)"):
            m.propagate(np.zeros(shape), Control(1.0, 0.0, 0.0), 1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="dt must be positive, got nan"):
        m.propagate(np.zeros((5, 3)), Control(1.0, 0.0, 0.0), float("nan"), np.random.default_rng(0))
    a = m.propagate(np.zeros((5, 3)), Control(1.0, 0.0, 0.0), 1.0, np.random.default_rng(0))
    assert np.array_equal(a, m.propagate(np.zeros((5, 3)), Control(1.0, 0.0, 0.0), 1.0, np.random.default_rng(0)))


def test_filter_names_a_sensor_whose_output_is_not_one_value_per_particle():
    class Scalar:
        def log_likelihood(self, states, obs):
            return -1.0  # would broadcast over every particle silently

    class Column:
        def log_likelihood(self, states, obs):
            return np.zeros((states.shape[0], 1))

    for bad, shape in ((Scalar(), r"\(\)"), (Column(), r"\(50, 1\)")):
        rng = np.random.default_rng(0)
        pf = ParticleFilter(MotionModel(), {"beacon": bad}, FilterConfig(n_particles=50, recovery=False), rng, angle_dim=2)
        pf.initialize(_uniform(50, rng))
        with pytest.raises(ValueError, match=rf"sensor 'beacon': log_likelihood returned shape {shape}, expected \(50,\)"):
            pf.step(Control(1.0, 0.0, 0.0), 1.0, {"beacon": 0.0})


def test_filter_refuses_an_angle_column_outside_the_states():
    with pytest.raises(ValueError, match=r"cfg.recovery is true .*pass one, or set recovery=False"):
        ParticleFilter(MotionModel(), {}, FilterConfig(), np.random.default_rng(0), angle_dim=2)
    for angle_dim in (1, 3):
        pf = ParticleFilter(MotionModel(), {}, FilterConfig(recovery=False), np.random.default_rng(0), angle_dim=angle_dim)
        with pytest.raises(ValueError, match=rf"shape \(10, 3\) with angle_dim {angle_dim}: expected \(N, D\) poses"):
            pf.initialize(np.zeros((10, 3)))


def test_looking_at_the_estimate_leaves_the_trajectory_as_it_was():
    """estimate() between steps (a live display) draws from its own generator, not the filter's."""
    truth = np.array([10.0, 50.0, np.pi / 2])

    def run(look: bool):
        pf = _pf(seed=3, recovery=False)
        out = []
        if look:  # the initial cloud is spread over the whole area: its estimate clusters a subsample
            assert pf.estimate().n_clusters >= 1
        for k in range(6):
            res = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": truth + [k + 1.0, 0.0, 0.0]})
            if look:
                assert pf.estimate().mean.shape == (3,)
            out.append(res.estimate.mean)
        return np.array(out)

    assert np.array_equal(run(False), run(True))


def test_weighted_stats_refuses_an_angle_column_or_weights_beyond_the_states():
    """The jitted loop reads unchecked: angle_dim 3 of (N, 3) states read memory past each row."""
    s = np.zeros((10, 3))
    for angle_dim, w in ((3, np.full(10, 0.1)), (-1, np.full(10, 0.1)), (2, np.full(9, 0.1))):
        with pytest.raises(ValueError, match=r"expected \(N, D\) states, \(N,\) weights and 0 <= angle_dim < D"):
            weighted_stats(s, w, angle_dim)


def test_a_yaw_column_the_motion_model_does_not_turn_is_an_error():
    """The motion model turns column 3 of (N, 4) states (2 of planar ones): an angle_dim that differs
    would average the altitude as an angle, silently."""
    rng = np.random.default_rng(0)
    pf = ParticleFilter(MotionModel(), {"gps": _Gauss(2.0)}, FilterConfig(recovery=False), rng, angle_dim=2)
    with pytest.raises(ValueError, match=r"angle_dim 2, but the motion model turns column 3 of \(N, 4\) states"):
        pf.initialize(np.column_stack([rng.uniform(0, 100, (50, 2)), np.full(50, 150.0), np.zeros(50)]))


def test_nan_log_likelihoods_are_reported_once_and_weighed_as_impossible():
    class _HalfNan(_Gauss):
        def log_likelihood(self, states, z):
            ll = super().log_likelihood(states, z)
            ll[::2] = np.nan
            return ll

    rng = np.random.default_rng(0)
    pf = ParticleFilter(MotionModel(), {"gps": _HalfNan(2.0)}, FilterConfig(n_particles=200, recovery=False), rng,
                        angle_dim=2)
    pf.initialize(_uniform(200, rng))
    with pytest.warns(UserWarning, match=r"sensor 'gps': log_likelihood returned NaN for 100 of 200 particles"):
        r = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, 0.0)})
    assert not r.degenerate and np.isfinite(pf.particles.log_w).any()
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not again on the next step
        pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (51.0, 50.0, 0.0)})


def test_an_unmeasured_altitude_outside_the_motion_range_is_reported():
    """Without a measured altitude the random walk keeps it in [alt_min, alt_max]: states at 30 m are moved
    to 100 m (the default floor), which a caller must hear of."""
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(0, 100, (20, 2)), np.full(20, 30.0), np.zeros(20)])
    mm = MotionModel()
    with pytest.warns(UserWarning, match=r"altitudes 30-30 m lie outside motion.alt_min/alt_max \[100, 600\] m"):
        out = mm.propagate(states, Control(1.0, 0.0, 0.0), 1.0, rng)
    assert np.all(out[:, 2] == 100.0)
    ok = MotionModel(MotionConfig(alt_min=10.0, alt_max=80.0))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ok.propagate(states, Control(1.0, 0.0, 0.0), 1.0, rng)
        MotionModel().propagate(states, Control(1.0, 0.0, 0.0, alt=30.0), 1.0, rng)  # measured: kept


class _Flat:
    """A sensor that says little: log-likelihood ``level`` for every particle (a compass, say)."""

    def __init__(self, level):
        self.level = level

    def log_likelihood(self, states, z):
        return np.full(states.shape[0], self.level)


def test_recovery_averages_are_kept_per_set_of_sensors():
    """A frame weighed by another set of sensors (the compass alone, where the labels are missing) has a
    likelihood on another scale: folded into the same averages it lifted w_fast above w_slow, and as it
    decayed the filter injected random poses into a cloud that tracked (review finding)."""
    def run(gap_sensors):
        cfg = FilterConfig(n_particles=2000, estimator=EstimatorConfig(eps_m=5.0, converge_spread_m=3.0))
        rng = np.random.default_rng(0)
        # "labels": a pose sensor whose log-likelihoods sit near -200, as a semantic frame's do
        pf = ParticleFilter(MotionModel(MotionConfig(sigma_v=0.2, sigma_xy_walk=0.2)),
                            {"gps": _Gauss(2.0), "level": _Flat(-200.0), "compass": _Flat(0.0)}, cfg, rng,
                            angle_dim=2, sampler=_uniform)
        pf.initialize(_uniform(2000, rng))
        truth, injected = np.array([20.0, 50.0]), []
        for k in range(45):
            truth = truth + np.array([1.0, 0.0])
            obs = {"gps": (truth[0], truth[1], np.pi / 2), "level": 0} if k != 15 else gap_sensors(truth)
            injected.append(pf.step(Control(1.0, 0.0, 0.0), 1.0, obs).injected)
        return injected

    steady = run(lambda t: {"gps": (t[0], t[1], np.pi / 2), "level": 0})
    gap = run(lambda t: {"compass": np.pi / 2})  # one frame without the labels: the compass alone
    assert sum(gap[16:]) == sum(steady[16:]) == 0, (gap, steady)


def test_tempering_is_a_share_of_what_the_possible_particles_hold():
    """Half the particles impossible (-inf): the ESS cannot exceed the other half's, so a target of 60 %
    of all of them drove beta to ~0 and the frame was thrown away; the target is 60 % of the possible."""
    rng = np.random.default_rng(0)
    n = 1000
    ll = np.where(np.arange(n) < 500, -np.inf, rng.uniform(-3.0, 0.0, n))
    log_w = np.full(n, -np.log(n))
    beta = temper(log_w, ll, 0.6)
    assert beta == 1.0  # 60 % of the 500 possible: reached at full weight
    assert temper(log_w, np.where(np.isfinite(ll), ll, -1e4), 0.6) < 1.0  # finite: the target is 60 % of all


def test_an_explicit_inject_of_zero_holds_on_a_degenerate_step_and_fixed_keeps_the_initial_size():
    """inject overrides the recovery fraction, also when every weight is -inf (it was replaced by
    inject_max); population fixed keeps the size initialize() was given (it jumped to n_particles)."""
    pf = _pf()
    r = pf.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (np.nan, np.nan, 0.0)}, inject=0.0)
    assert r.degenerate and r.injected == 0
    cfg = FilterConfig(n_particles=5000, estimator=EstimatorConfig(eps_m=5.0, converge_spread_m=3.0), recovery=False)
    rng = np.random.default_rng(0)
    small = ParticleFilter(MotionModel(MotionConfig()), {"gps": _Gauss(2.0)}, cfg, rng, angle_dim=2)
    small.initialize(_uniform(200, rng))
    for _ in range(3):
        r = small.step(Control(1.0, 0.0, 0.0), 1.0, {"gps": (50.0, 50.0, 0.0)})
    assert r.resampled and r.n_particles == 200


def test_a_zero_weight_last_particle_is_never_drawn():
    """The cumulative sum's end was set to 1: the last particle took whatever rounding left, even at
    weight 0 (ten weights of 0.1 sum to 0.9999999999999999)."""
    from localize.resample import _from_cdf

    w = np.array([0.1] * 10 + [0.0])
    assert np.cumsum(w)[-2] < 1.0  # the rounding the old code handed to the last particle
    assert _from_cdf(w, np.array([np.nextafter(1.0, 0.0)]))[0] == 9  # the largest u below 1
    for name, fn in RESAMPLERS.items():
        assert not (fn(w, 10_000, np.random.default_rng(1)) == 10).any(), name


def test_odometry_consistency_adds_how_far_the_estimate_moved_against_the_odometry():
    """Estimates that follow the odometry add nothing; one dragged 6 m off its kept past adds the mean squared
    offset per axis; the window keeps its last ``frames`` compact estimates and starts over on a spread
    cloud, a re-localization and a jump beyond jump_m."""
    from localize.camera import integrate_odometry
    from localize.estimate import OdometryConsistency

    oc = OdometryConsistency(frames=3, jump_m=50.0)
    xs, ys, ws = integrate_odometry(100.0, 200.0, 0.4, [5.0] * 6, [1.0] * 6, [0.05] * 6, [1.0] * 6)
    got = []
    for k in range(6):
        if k:
            oc.move(5.0, 1.0, 0.05, 1.0)
        got.append(oc.update(np.array([xs[k], ys[k], 150.0, ws[k]]), compact=True))
    np.testing.assert_allclose(got, 0.0, atol=1e-18)  # on the dead-reckoned path: no term
    oc.move(5.0, 1.0, 0.05, 1.0)
    nx, ny, _ = integrate_odometry(xs[5], ys[5], ws[5], [5.0], [1.0], [0.05], [1.0])
    off = np.array([6.0, 0.0])
    var = oc.update(np.array([nx[1] + off[0], ny[1] + off[1], 150.0, ws[5]]), compact=True)
    assert var == pytest.approx(36.0 / 2)  # each of the 3 kept estimates is 6 m off in x: (36 + 0) / 2 per axis
    # the window holds 3: the dragged one and the two before it; carried one more step without a drag
    oc.move(0.0, 0.0, 0.0, 1.0)
    here = np.array([nx[1], ny[1], 150.0, ws[5]])
    assert oc.update(here, compact=True) == pytest.approx((36.0 / 2 + 0 + 0) / 3, rel=1e-9)
    # a spread cloud starts the window over: nothing kept, nothing added, and the next frame starts afresh
    assert oc.update(here + [30.0, 0, 0, 0], compact=False) == 0.0
    assert oc.update(here, compact=True) == 0.0
    assert oc.update(here + [8.0, 0, 0, 0], compact=True) == pytest.approx(32.0)
    assert oc.update(here, compact=True, restart=True) == 0.0  # a re-localization
    assert oc.update(here + [60.0, 0, 0, 0], compact=True) == 0.0  # a jump to another cluster
    assert OdometryConsistency(frames=0, jump_m=50.0).update(here, compact=True) == 0.0  # off
