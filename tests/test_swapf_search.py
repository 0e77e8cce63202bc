"""The exhaustive track search (localize.swapf.search) on tiny synthetic scenes."""

import math
import re

import numpy as np
import pytest

from localize.formats import Camera, Telemetry, wrap_angle
from localize.metrics import compute_metrics
from localize.schema import ConfigError, from_dict
from localize.swapf.config import LocalizeConfig
from localize.swapf.localizer import Localizer, localize_flight
from localize.swapf.search import SearchConfig, TrackSearch
from scene import block_map, render, straight_flight

CAM = Camera(160, 160, 60.0)


@pytest.fixture(scope="module")
def smap():
    return block_map(500, 700, seed=3, n_blocks=500)


def _cfg(**over):
    base = {"filter": {"n_particles": 3000}, "observation": {"n_samples": 512}, "search": {"enabled": True}}
    for k, v in over.items():
        base.setdefault(k, {}).update(v)
    return from_dict(LocalizeConfig, base)


def _search(loc, **kw):
    sc = loc.cfg.sensor
    return TrackSearch(loc.dmap, loc.sensor.gsd_per_alt, sc.floor, sc.floor, sc.temperature, SearchConfig(enabled=True, **kw))


def test_a_frame_score_is_the_sensor_log_likelihood_at_the_cell_centres(smap):
    """With one-pixel cells, every track's score is the filter's own log-likelihood of that pose."""
    cfg = _cfg()
    loc = Localizer(smap, CAM, cfg, np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=1.0, yaw_bins=16, sigma_m=9.0)
    loc.sensor.sigma = 9.0
    loc.sensor._build_curve()
    obs = loc.observe(render(smap, CAM, (310.0, 240.0, 150.0, 0.7)))
    s.start()
    rng = np.random.default_rng(1)
    for j in (0, 5, 11):
        ll = s.frame_log_likelihood(obs, 150.0, j)
        r, q = rng.integers(0, s.hg, 40), rng.integers(0, s.wg, 40)
        poses = np.column_stack([q + 0.5, r + 0.5, np.full(40, 150.0), np.full(40, s.yaw0[j])])
        ref = loc.sensor.log_likelihood(poses, obs)
        # equal up to the float32 rounding of samples that fall on a pixel boundary
        assert np.allclose(ll[r, q], ref, atol=0.5)
        assert np.corrcoef(ll[r, q], ref)[0, 1] > 0.999
    # a track displaced farther than the cached planes' padding reaches: the DFTs are redone, wider
    pad = s._spec[0]
    s.dx[:], s.dy[:] = 3.0 * pad, -2.0 * pad
    ll = s.frame_log_likelihood(obs, 150.0, 5)
    assert s._spec[0] > 3 * pad
    r, q = rng.integers(0, s.hg, 40), rng.integers(0, s.wg, 40)
    poses = np.column_stack([q + 0.5 + 3.0 * pad, r + 0.5 - 2.0 * pad, np.full(40, 150.0), np.full(40, s.yaw0[5])])
    ref = loc.sensor.log_likelihood(poses, obs)
    assert np.allclose(ll[r, q], ref, atol=0.5)


def _flight(smap, n=12, seed=0, noise=0.05):
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.03, alt=150.0)
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        lab = render(smap, CAM, gt.poses[i])
        flip = rng.random(lab.shape) < noise
        lab[flip] = rng.integers(0, 7, flip.sum())
        frames.append((i, lab))
    return gt, tel, frames


def test_the_best_track_is_the_true_one_and_its_margin_grows(smap):
    gt, tel, frames = _flight(smap, n=9)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=48, every=1)
    s.start()
    margins = []
    for i, lab in frames:
        if i:
            s.move(tel.vx[i - 1], tel.vy[i - 1], tel.yaw_rate[i - 1], tel.t[i] - tel.t[i - 1])
        assert s.add(loc.observe(lab), 150.0)
        pose, margin = s.best(50.0)
        margins.append(margin)
    assert math.hypot(pose[0] - gt.x[-1], pose[1] - gt.y[-1]) <= 1.5 * s.cell_m
    assert abs(wrap_angle(pose[3] - gt.yaw[-1])) <= math.radians(7.5)
    assert margins[-1] > 10.0 and margins[-1] > margins[0]


def test_regridding_keeps_each_tracks_evidence_and_place(smap):
    gt, tel, frames = _flight(smap, n=6)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=48, every=1)
    s.start()
    for i, lab in frames:
        if i:
            s.move(tel.vx[i - 1], tel.vy[i - 1], tel.yaw_rate[i - 1], tel.t[i] - tel.t[i - 1])
        s.add(loc.observe(lab), 150.0)
    before, m_before = s.best(50.0)
    top = float(s.acc.max())
    s.regrid()
    after, m_after = s.best(50.0)
    assert float(s.acc.max()) == top and m_after == pytest.approx(m_before, abs=1e-3)
    assert np.allclose(after[:2], before[:2], atol=1e-6) and after[3] == pytest.approx(before[3])
    # the anchor cells are now where the tracks are: every displacement is under half a cell
    assert np.all(np.abs(s.dx) <= 0.5 * s.cell_m + 1e-9) and np.all(np.abs(s.dy) <= 0.5 * s.cell_m + 1e-9)


def test_regridding_lets_a_track_take_its_neighbours_evidence_less_the_drift_cost(smap):
    """The true track drifts from every dead-reckoned one: on re-anchoring a cell takes the best of its
    neighbours (one cell, one heading bin) less drift_nats, and nothing farther."""
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=8, drift_nats=2.0)
    s.start()
    s.acc[:] = -100.0
    s.acc[3, 40, 40] = -10.0
    s.regrid()  # no displacement: a pure neighbour step
    assert s.acc[3, 40, 40] == -10.0  # its own evidence is the best it can take
    for j, r, q in [(3, 41, 41), (3, 39, 40), (2, 40, 40), (4, 41, 39)]:
        assert s.acc[j, r, q] == pytest.approx(-12.0)
    assert s.acc[3, 42, 40] == -100.0 and s.acc[1, 40, 40] == -100.0 and s.acc[5, 40, 40] == -100.0
    off = _search(loc, cell_m=4.0, yaw_bins=8, drift_nats=None)
    off.start()
    off.acc[:] = -100.0
    off.acc[3, 40, 40] = -10.0
    off.regrid()
    assert off.acc[3, 41, 41] == -100.0


def test_no_track_falls_more_than_the_cap_below_the_best(smap):
    """The cap mixes a uniform prior into every scored frame: the margin is bounded, so a track that led
    for long can be overtaken once the frames say otherwise."""
    gt, tel, frames = _flight(smap, n=4)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=16, every=1, evidence_cap_nats=5.0, margin_nats=1.0)
    s.start()
    for i, lab in frames:
        if i:
            s.move(tel.vx[i - 1], tel.vy[i - 1], tel.yaw_rate[i - 1], tel.t[i] - tel.t[i - 1])
        s.add(loc.observe(lab), 150.0)
        assert float(s.acc.max() - s.acc.min()) <= 5.0 + 1e-4
    assert s.best(50.0)[1] <= 5.0 + 1e-4


def test_the_margin_excludes_only_tracks_that_end_near_the_best(smap):
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=8)
    s.start()
    s.acc[:] = -100.0
    s.acc[2, 50, 60] = 0.0  # the best track
    s.acc[5, 52, 61] = -1.0  # another heading ending 9 m from it: not a rival
    s.acc[3, 10, 10] = -7.0  # far away: the rival
    pose, margin = s.best(50.0)
    assert margin == pytest.approx(7.0)
    assert pose[0] == pytest.approx(60.5 * s.cell_m) and pose[1] == pytest.approx(50.5 * s.cell_m)


def test_the_search_finds_what_a_thin_cloud_misses_and_reproducibly(smap):
    """1,000 particles drawn uniformly over the map, noisy frames: the filter alone is not converged
    after 16 frames; with the search it is confirmed at the truth within 8."""
    gt, tel, frames = _flight(smap, n=16, noise=0.3)
    over = dict(filter={"n_particles": 1000}, init={"mode": "uniform"})
    alone = compute_metrics(localize_flight(smap, CAM, frames, tel, _cfg(search={"enabled": False}, **over), seed=0).trajectory, gt)
    assert alone["convergence_index"] is None
    res = localize_flight(smap, CAM, frames, tel, _cfg(**over), seed=0)
    m = compute_metrics(res.trajectory, gt, res.covariances)
    assert m["convergence_index"] is not None and m["convergence_index"] <= 8
    assert m["recall10"] == 1.0
    scored = [r.search_margin for r in res.records if np.isfinite(r.search_margin)]
    assert len(scored) >= 2 and scored[-1] >= 10.0  # what pointed the filter at the truth
    again = localize_flight(smap, CAM, frames, tel, _cfg(**over), seed=0)
    assert np.array_equal(res.trajectory.poses, again.trajectory.poses)


def test_a_confirmed_estimate_keeps_being_scored_at_the_slower_rate(smap):
    """Once confirmed, the search still scores every every_confirmed-th frame (so the true track keeps
    its lead), and the confirmed estimate stays on the truth."""
    gt, tel, frames = _flight(smap, n=30, noise=0.3)
    over = dict(filter={"n_particles": 1000}, init={"mode": "uniform"})
    res = localize_flight(smap, CAM, frames, tel, _cfg(**over), seed=0)
    conv = np.array([r.converged for r in res.records])
    scored = np.array([np.isfinite(r.search_margin) for r in res.records])
    k = int(np.argmax(conv))
    assert conv[k:].all()
    gaps = np.diff(np.nonzero(scored[k + 1 :])[0])
    assert scored[k + 1 :].sum() >= 3 and np.all(gaps == 6)  # every_confirmed (default 6), not every (2)
    m = compute_metrics(res.trajectory, gt, res.covariances)
    assert m["recall10"] == 1.0
    assert min(r.search_margin for r, s in zip(res.records[k + 1 :], scored[k + 1 :]) if s) >= 10.0


def test_the_search_needs_a_measured_altitude(smap):
    with pytest.warns(UserWarning, match=r"search.enabled: the track search needs a measured altitude.*off for this flight"):
        assert Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=False).search is None
    assert Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True).search is not None
    assert Localizer(smap, CAM, _cfg(search={"enabled": False}), np.random.default_rng(0), has_alt=True).search is None


@pytest.mark.parametrize("over, match", [
    ({"search": {"enabled": True}, "sensor": {"likelihood": "published"}}, "search.enabled"),
    ({"search": {"window_frames": 4, "every": 2, "min_frames": 3}},
     "search.window_frames: got 4, expected >= every x min_frames (6)"),
    ({"search": {"yaw_bins": 2}}, "search.yaw_bins: got 2, expected 4..720"),
    ({"search": {"inject_fraction": 1.0}}, "search.inject_fraction / inject_weight: got 1.0 / 0.5, expected (0, 1)"),
    ({"search": {"cell_m": 0}}, "search.cell_m / sigma_m / agree_m: got 0.0 / 10.0 / 15.0, expected > 0"),
    ({"search": {"margin_nats": 50.0, "evidence_cap_nats": 40.0}},
     "search.margin_nats / evidence_cap_nats: got 50.0 / 40.0, expected 0 <= margin_nats < evidence_cap_nats"),
    ({"search": {"drift_nats": 0.0}}, "search.drift_nats: got 0.0, expected > 0 or null"),
    ({"search": {"max_memory_gib": 0}}, "search.max_memory_gib: got 0.0, expected > 0"),
    ({"search": {"veto_margin_nats": -1}}, "search.veto_margin_nats: got -1.0, expected >= 0"),
])
def test_search_settings_that_cannot_work_are_config_errors(over, match):
    with pytest.raises(ConfigError, match=re.escape(match)):
        from_dict(LocalizeConfig, over).validate()


def test_a_grid_too_large_for_the_memory_cap_is_a_clear_error(smap):
    """500 x 700 m at 1 m cells x 48 headings: 0.31 GiB at its peak (about five float32 arrays of every
    hypothesis), over a 0.1 GiB cap; the error names the keys."""
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    with pytest.raises(ValueError, match=r"need 0\.313 GiB, more than search\.max_memory_gib \(0\.1\).*search\.cell_m"):
        _search(loc, cell_m=1.0, max_memory_gib=0.1)
    search = _search(loc, cell_m=2.0, max_memory_gib=0.1)  # a quarter of it (0.078 GiB) fits
    search.start()
    assert search.acc.shape == (48, 250, 350)  # 48 headings x the 2 m cells of 500 x 700 m


def test_an_unknown_search_key_is_rejected():
    with pytest.raises(ConfigError, match=r"search: unknown key\(s\) \['cells_m'\]"):
        from_dict(LocalizeConfig, {"search": {"cells_m": 4.0}})


def _veto_case(smap, best_xy, margin, **search):
    """A localizer whose search's last scored best track ends at ``best_xy`` with ``margin``, not due
    to score this frame, and a compact estimate at (250, 250)."""
    from localize.estimate import Estimate
    from localize.swapf.convergence import ConvergenceMonitor

    loc = Localizer(smap, CAM, _cfg(search=search), np.random.default_rng(0), has_alt=True)
    mon = ConvergenceMonitor(loc, loc.cfg.convergence, np.random.default_rng(1))
    mon.confident, mon.fit_ref = True, -10.0
    s = loc.search
    s.start()
    s.frames, s.age = 5, 1  # every 2: this frame is not scored
    s.alt = 150.0
    s.kept = (0, int(best_xy[1] // s.cell_m), int(best_xy[0] // s.cell_m), margin)  # heading bin 0: yaw 0
    e = Estimate(np.array([250.0, 250.0, 150.0, 0.0]), np.eye(4), 1.0, 2.0, 1, True)
    loc.pf.initialize(e.mean + np.random.default_rng(2).normal(0, 1, (1000, 4)))
    return loc, mon, e


@pytest.mark.parametrize("best_xy, margin, was, expect", [
    ((400.0, 100.0), 1.0, False, False),  # newly confirmed, the whole map prefers a far place: vetoed
    ((260.0, 255.0), 1.0, False, True),  # the best track is the estimate's: kept (veto_margin_nats 0)
    ((400.0, 100.0), 1.0, True, True),  # confirmed before; a small lead elsewhere (not scored now) is no reason
])
def test_the_search_vetoes_a_confirmation_it_does_not_share(smap, best_xy, margin, was, expect):
    from localize.swapf.localizer import _search_step

    loc, mon, e = _veto_case(smap, best_xy, margin, veto_margin_nats=0.0)
    _, injected, conv = _search_step(loc, mon, e, None, 150.0, True, was)
    assert conv is expect and mon.confident is expect and injected == 0
    assert (mon.fit_ref is None) is (not expect)  # withheld: no longer trusted at its fit level either
    loc, mon, e = _veto_case(smap, best_xy, margin, veto=False)
    assert _search_step(loc, mon, e, None, 150.0, True, was)[2] is True  # search.veto: false keeps the old rule


@pytest.mark.parametrize("margin, was, expect", [(1.0, False, False), (6.0, False, True), (1.0, True, True)])
def test_a_new_confirmation_can_require_the_search_lead(smap, margin, was, expect):
    """search.veto_margin_nats 5: the best track is the estimate's, but a new confirmation also needs
    it to lead by 5 nats; a standing one is not re-examined on a small margin."""
    from localize.swapf.localizer import _search_step

    loc, mon, e = _veto_case(smap, (260.0, 255.0), margin, veto_margin_nats=5.0)
    assert _search_step(loc, mon, e, None, 150.0, True, was)[2] is expect
    loc, mon, e = _veto_case(smap, (260.0, 255.0), 9.0)  # the default (10): only the search confirms
    assert _search_step(loc, mon, e, None, 150.0, True, False)[2] is False


def test_after_a_relocalization_no_new_confirmation_before_the_search_scores(smap):
    """A re-localization restarts the search, which has no best track for its first frames: a new
    confirmation then is withheld (it was let through before, and on a segmented map one confirmed a
    wrong place), a standing one is kept, search.veto: false keeps the monitor's verdict, and at the
    flight's start (the search not restarted by a re-localization) the monitor's verdict stands."""
    from localize.swapf.localizer import _search_step

    for was, veto, reloc, expect in ((False, True, True, False), (True, True, True, True),
                                     (False, False, True, True), (False, True, False, True)):
        loc, mon, e = _veto_case(smap, (260.0, 255.0), 20.0, veto=veto)
        loc.search.stop()  # restarted on this frame: no scored track
        mon.relocalized = reloc
        margin, injected, conv = _search_step(loc, mon, e, None, 150.0, True, was)
        assert loc.search.last_best is None and loc.search.after_relocalization is reloc
        assert np.isnan(margin) and injected == 0
        assert conv is expect and mon.confident is expect and (mon.fit_ref is None) is (not expect)


def test_a_clear_lead_elsewhere_withdraws_a_standing_confirmation(smap):
    """A confirmed estimate loses its confirmation when a scored frame puts the best track far away by
    search.margin_nats or more (and keeps it when the lead is smaller)."""
    from localize.swapf.localizer import _search_step

    for margin, expect in ((12.0, False), (5.0, True)):
        loc, mon, e = _veto_case(smap, (400.0, 100.0), margin)
        s = loc.search
        s.age = 0  # due to score this frame; its best replaced by this one
        s.add = lambda obs, alt, every=None: True
        s.keep_best = lambda excl, m=margin: setattr(s, "kept", (0, int(100.0 // s.cell_m), int(400.0 // s.cell_m), m))
        got_margin, injected, conv = _search_step(loc, mon, e, object(), 150.0, True, True)
        assert got_margin == margin and conv is expect and mon.confident is expect
        assert (injected > 0) is (not expect)  # withdrawn: particles redrawn around the best track


def test_the_best_track_near_a_place_and_the_lead_over_it(smap):
    """best_near: the best evidence of the tracks (any heading) now ending within the radius; lead_over:
    how far the best track anywhere is ahead of it (inf where no track ends: off the map)."""
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=8)
    s.start()
    s.acc[:] = -100.0
    s.acc[2, 50, 60] = 0.0  # the best track, at (242, 202) m
    s.acc[5, 20, 20] = -30.0  # at (82, 82) m
    s.acc[1, 22, 21] = -25.0  # at (86, 90) m: 8.9 m from it, another heading
    s.dx[6], s.dy[6] = 40.0, 0.0  # heading 6 has moved 40 m east: its cell (20, 10) now ends at (82, 82) m
    s.acc[6, 20, 10] = -20.0
    assert s.best_near(np.array([82.0, 82.0]), 5.0) == pytest.approx(-20.0)
    assert s.best_near(np.array([82.0, 82.0]), 10.0) == pytest.approx(-20.0)
    s.acc[6, 20, 10] = -100.0
    assert s.best_near(np.array([82.0, 82.0]), 5.0) == pytest.approx(-30.0)  # (1, 22, 21) is 8.9 m off
    assert s.best_near(np.array([82.0, 82.0]), 10.0) == pytest.approx(-25.0)
    assert s.lead_over(np.array([82.0, 82.0]), 10.0) == pytest.approx(25.0)
    assert s.lead_over(np.array([242.0, 202.0]), 3.0) == pytest.approx(0.0)
    assert s.lead_over(np.array([-500.0, -500.0]), 10.0) == math.inf


def test_the_streak_counts_scored_frames_with_the_best_track_in_one_place(smap):
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=8, agree_m=15.0)
    s.start()
    s.acc[:] = -100.0
    s.acc[2, 50, 60] = 0.0
    for n in (1, 2, 3):
        s.keep_best(50.0)
        assert s.streak == n
    s.acc[2, 52, 62] = 1.0  # a neighbour (11 m away) takes the lead: the same place
    s.keep_best(50.0)
    assert s.streak == 4
    s.acc[5, 10, 10] = 2.0  # a far track does: the streak starts again
    s.keep_best(50.0)
    assert s.streak == 1
    s.start()
    assert s.streak == 0


@pytest.mark.parametrize("est_evidence, lead_nats, streak, was, injects", [
    (-30.0, 20.0, 6, False, True),  # the estimate's track trails the best by 30 nats: shown the best track
    (-10.0, 20.0, 6, False, False),  # by 10: not far enough behind (the best's margin, 5, is no clear lead either)
    (-30.0, 20.0, 5, False, False),  # the best track has led from that place for under a window (12 frames / every 2)
    (-30.0, None, 6, False, False),  # search.lead_nats: null, only a clear margin points the filter
    (-30.0, 20.0, 6, True, False),  # the last frame was confirmed (since the search started): no longer
])
def test_an_estimate_far_behind_the_best_track_is_shown_it_before_the_margin_is_clear(smap, est_evidence, lead_nats,
                                                                                      streak, was, injects):
    """Until a confirmation since the search (re)started; a restart clears that."""
    from localize.swapf.localizer import _search_step

    loc, mon, e = _veto_case(smap, (400.0, 100.0), 5.0, lead_nats=lead_nats)
    s = loc.search
    s.age = 0
    s.acc[:] = -100.0
    r0, q0 = int(100.0 // s.cell_m), int(400.0 // s.cell_m)
    s.acc[0, r0, q0] = 0.0
    s.acc[0, int(250.0 // s.cell_m), int(250.0 // s.cell_m)] = est_evidence  # the estimate's own track
    s.add = lambda obs, alt, every=None: True
    s.keep_best = lambda excl: (setattr(s, "kept", (0, r0, q0, 5.0)), setattr(s, "streak", streak))
    margin, injected, conv = _search_step(loc, mon, e, object(), 150.0, False, was)
    assert margin == 5.0 and conv is False
    assert (injected > 0) is injects
    assert s.confirmed is was
    if was:
        s.start()
        assert s.confirmed is False
    if injects:  # redrawn around the best track, as a clear margin would
        near = np.hypot(loc.pf.particles.states[:, 0] - 400.0, loc.pf.particles.states[:, 1] - 100.0) < 30.0
        assert near.sum() == injected


def test_the_kept_best_track_moves_on_between_scored_frames_and_through_regridding(smap):
    """``last_best`` is the last scored frame's best track where it is now: carried by the telemetry
    like every track (a confirmed estimate is scored only every 6 frames, up to 6 frames of flight),
    and still the same place after a re-anchoring shifted its plane."""
    gt, tel, frames = _flight(smap, n=9)
    loc = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    s = _search(loc, cell_m=4.0, yaw_bins=48, every=1)
    s.start()
    for i, lab in frames[:5]:
        if i:
            s.move(tel.vx[i - 1], tel.vy[i - 1], tel.yaw_rate[i - 1], tel.t[i] - tel.t[i - 1])
        s.add(loc.observe(lab), 150.0)
    pose, margin = s.keep_best(50.0)
    assert np.array_equal(s.last_best[0], pose) and s.last_best[1] == margin
    assert math.hypot(pose[0] - gt.x[4], pose[1] - gt.y[4]) <= 1.5 * s.cell_m
    for i in range(5, 9):  # four frames of flight (about 38 m), none scored
        s.move(tel.vx[i - 1], tel.vy[i - 1], tel.yaw_rate[i - 1], tel.t[i] - tel.t[i - 1])
    now = s.last_best[0]
    assert math.hypot(now[0] - gt.x[8], now[1] - gt.y[8]) <= 1.5 * s.cell_m  # with the vehicle, not 38 m behind
    assert abs(wrap_angle(now[3] - gt.yaw[8])) <= math.radians(7.5)
    s.regrid()
    assert np.allclose(s.last_best[0], now)  # the same track, re-anchored
    s.start()
    assert s.last_best is None  # a restarted search has scored nothing yet


def test_the_search_rate_follows_the_monitors_verdict_before_the_veto(smap):
    """The rate is every_confirmed (6) while the monitor confirms, whatever the last frame's final
    verdict and whether the veto then withholds it (a documented choice, measured: scoring vetoed
    stretches at every (2) did worse on the held-out flights), and every (2) while it does not."""
    from localize.swapf.localizer import _search_step

    for conv, was, expect in ((True, False, 6), (True, True, 6), (False, True, 2), (False, False, 2)):
        loc, mon, e = _veto_case(smap, (400.0, 100.0), 20.0)
        asked = []
        loc.search.add = lambda obs, alt, every=None: asked.append(every) or False
        _search_step(loc, mon, e, object(), 150.0, conv, was)
        assert asked == [expect]


def test_a_jump_confirmed_again_at_once_is_a_new_confirmation_for_the_veto(smap):
    """The monitor can confirm the track it jumped to on the jump's own frame (one probe with a clear
    margin). The last frame's verdict was the old track's, so the veto treats this as a new
    confirmation: it needs the search's lead (veto_margin_nats 10; here 5) like any other."""
    from localize.swapf.localizer import _search_step

    loc, mon, e = _veto_case(smap, (260.0, 255.0), 5.0)
    assert _search_step(loc, mon, e, None, 150.0, True, True)[2] is True  # a standing confirmation: kept
    loc, mon, e = _veto_case(smap, (260.0, 255.0), 5.0)
    mon.jumped = True
    assert _search_step(loc, mon, e, None, 150.0, True, True)[2] is False and not mon.confident


def test_while_lost_the_filter_reseeds_and_the_search_replaces_that_unless_told_otherwise():
    """Not converged, the monitor re-seeds convergence.reseed_fraction of the cloud each frame; with the
    track search on it does not (search.replaces_reseed, default true), unless replaces_reseed is false.
    A map of one class never lets the cloud converge, and gives the search no lead to inject around."""
    from localize.formats import SemanticMap
    from localize.taxonomy import SAT_CLASSES

    flat = SemanticMap(np.full((400, 500), SAT_CLASSES.index("ground"), np.uint8), 1.0, SAT_CLASSES)
    gt, tel = straight_flight(200.0, 250.0, 1.2, 6, speed=8.0, yaw_rate=0.0, alt=150.0)
    frames = [(i, render(flat, CAM, gt.poses[i])) for i in range(6)]
    n = 600

    def injected(search: bool, replaces: bool = True) -> list[int]:
        cfg = _cfg(filter={"n_particles": n}, convergence={"reseed_fraction": 0.1},
                   search={"enabled": search, "replaces_reseed": replaces})
        res = localize_flight(flat, CAM, frames, tel, cfg, seed=0)
        assert not any(r.converged for r in res.records)
        return [r.injected for r in res.records[1:]]

    assert injected(search=False) == [60] * 5  # 10 % of 600, every frame after the first
    assert injected(search=True) == [0] * 5
    assert injected(search=True, replaces=False) == [60] * 5
