"""The label-fit check: how much better than chance a frame's labels agree with the map at the estimate."""

import warnings

import numpy as np
import pytest

from localize.formats import Camera, SemanticMap
from localize.schema import ConfigError, from_dict
from localize.swapf.config import LocalizeConfig
from localize.swapf.labelfit import GRID, agreement, chance_xy, label_fit
from localize.swapf.localizer import LABEL_FIT_MIN_CHECKS, OnlineLocalizer, localize_flight
from scene import block_map, render, straight_flight

CAM = Camera(160, 160, 60.0)


@pytest.fixture(scope="module")
def smap():
    return block_map(500, 700, seed=3, n_blocks=500)


def _cfg(**conv):
    return from_dict(LocalizeConfig, {"filter": {"n_particles": 1500}, "observation": {"n_samples": 256},
                                      "convergence": conv})


def _observe(online, labels):
    return online.localizer.observe(labels)


def test_right_labels_fit_at_the_true_pose_and_not_elsewhere(smap):
    """At the true pose nearly every sample's class lies on the map where it projects; 60 m off, or with the
    frame's classes shuffled, no better than at the fixed chance poses."""
    gt, _ = straight_flight(200.0, 300.0, 1.2, 1, speed=8.0, alt=150.0)
    truth = gt.poses[0]
    online = OnlineLocalizer(smap, CAM, _cfg(), seed=0, has_alt=True)
    loc = online.localizer
    lab = render(smap, CAM, truth)
    obs = _observe(online, lab)
    chance = chance_xy(loc.dmap)
    assert chance.shape == (GRID * GRID, 3) and np.array_equal(chance, chance_xy(loc.dmap))  # fixed: no random draw
    tol = 3.0 / smap.meters_per_pixel
    a, on = agreement(loc.dmap, loc.sensor.gsd_per_alt, truth[None], obs, tol)
    assert a.shape == on.shape == (1,) and a[0] > 0.95 and on[0] == 1.0
    right = label_fit(loc.dmap, loc.sensor.gsd_per_alt, truth, obs, tol, chance)
    off = label_fit(loc.dmap, loc.sensor.gsd_per_alt, truth + [60.0, -40.0, 0, 0.7], obs, tol, chance)
    assert right > 0.8 and abs(off) < 0.35 and right > off + 0.5
    # the same frame with its labels permuted among the classes (a segmenter of another world)
    perm = lab.copy()
    for a_, b_ in ((0, 2), (2, 3), (3, 0)):
        perm[lab == a_] = b_
    wrong = label_fit(loc.dmap, loc.sensor.gsd_per_alt, truth, _observe(online, perm), tol, chance)
    assert wrong < 0.3


def test_labels_that_fit_nowhere_warn_once_and_right_ones_never(smap):
    """The check itself: measured on converged frames only, every label_fit_every-th; the warning once the
    median of the last measurements (LABEL_FIT_MIN_CHECKS at least) is below label_fit_min."""
    gt, _ = straight_flight(200.0, 300.0, 1.2, 1, speed=8.0, alt=150.0)
    truth = gt.poses[0]
    lab = render(smap, CAM, truth)

    class Est:  # the estimate at the true pose
        mean = truth

    for labels, expect in ((lab, False), (np.roll(lab, 60, axis=1), True)):
        online = OnlineLocalizer(smap, CAM, _cfg(label_fit_every=2), seed=0, has_alt=True)
        obs = _observe(online, labels)
        assert np.isnan(online._check_label_fit(Est, obs, False, 0))  # not converged: not measured
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fits = [online._check_label_fit(Est, obs, True, k) for k in range(4 * LABEL_FIT_MIN_CHECKS)]
        measured = [f for f in fits if np.isfinite(f)]
        assert len(measured) == 2 * LABEL_FIT_MIN_CHECKS and np.isfinite(fits[0]) and np.isnan(fits[1])
        said = [str(w.message) for w in caught if "barely fit the map" in str(w.message)]
        assert len(said) == (1 if expect else 0), said
        if expect:
            assert f"at frame {2 * (LABEL_FIT_MIN_CHECKS - 1)};" in said[0] and "convergence.label_fit_min (0.2)" in said[0]
    off = OnlineLocalizer(smap, CAM, _cfg(label_fit_min=0.0), seed=0, has_alt=True)
    assert np.isnan(off._check_label_fit(Est, _observe(off, lab), True, 0))  # 0: off


def test_a_new_place_or_stretch_starts_the_window_over(smap):
    """Measurements of an earlier place (before a re-localization, a jump or an unconverged stretch) are not
    counted with the new place's: 4 misfits, a re-localization, 4 more do not warn; 8 in one stretch do."""
    gt, _ = straight_flight(200.0, 300.0, 1.2, 1, speed=8.0, alt=150.0)

    class Est:
        mean = gt.poses[0]

    bad = np.roll(render(smap, CAM, gt.poses[0]), 60, axis=1)
    for breaks, expect in (("relocalized", False), ("unconverged", False), (None, True)):
        online = OnlineLocalizer(smap, CAM, _cfg(label_fit_every=1), seed=0, has_alt=True)
        obs = _observe(online, bad)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for k in range(2 * (LABEL_FIT_MIN_CHECKS - 1)):
                if k == LABEL_FIT_MIN_CHECKS - 1 and breaks == "unconverged":
                    online._check_label_fit(Est, obs, False, k)
                online._check_label_fit(Est, obs, True, k, new_place=k == LABEL_FIT_MIN_CHECKS - 1 and breaks == "relocalized")
        assert any("barely fit the map" in str(w.message) for w in caught) == expect, breaks


def test_a_right_pose_by_the_maps_edge_is_not_a_misfit(smap):
    """Ground beyond the map's edge is not mapped: its samples say nothing. A right pose 20 m inside the edge
    of a map cut through the city fits as well as one in the middle; a view mostly off the map is not scored."""
    gt, _ = straight_flight(200.0, 300.0, 1.2, 1, speed=8.0, alt=150.0)
    pose = gt.poses[0].copy()
    lab = render(smap, CAM, pose)  # the camera sees the whole city
    for cut_m, expect in ((pose[0] + 20.0, "fit"), (pose[0] - 30.0, "nan")):
        cut = SemanticMap(smap.labels[:, : int(cut_m)].copy(), smap.meters_per_pixel, smap.classes)
        online = OnlineLocalizer(cut, CAM, _cfg(), seed=0, has_alt=True)
        loc = online.localizer
        fit = label_fit(loc.dmap, loc.sensor.gsd_per_alt, pose, _observe(online, lab), 3.0, chance_xy(loc.dmap))
        assert (fit > 0.8) if expect == "fit" else np.isnan(fit), (cut_m, fit)


def test_a_tolerance_the_distance_cap_hides_turns_the_check_off_with_a_word(smap):
    """At or above the distance cap every sample agrees whatever its class (a 0.03 m/px map at 3 m): off, said
    once, not a fit of 1.0."""
    gt, _ = straight_flight(200.0, 300.0, 1.2, 1, speed=8.0, alt=150.0)

    class Est:
        mean = gt.poses[0]

    online = OnlineLocalizer(smap, CAM, _cfg(label_fit_tol_m=150.0, label_fit_every=1), seed=0, has_alt=True)
    obs = _observe(online, render(smap, CAM, gt.poses[0]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fits = [online._check_label_fit(Est, obs, True, k) for k in range(3)]
    assert np.all(np.isnan(fits))
    said = [str(w.message) for w in caught if "label_fit_tol_m" in str(w.message)]
    assert len(said) == 1 and "150 map pixels at 1 m/px, at least sensor.distance_cap_px (100)" in said[0]


def test_the_check_leaves_the_trajectory_as_it_was_and_is_in_the_diagnostics(smap):
    """It draws nothing from the filter's random stream: the same poses with it on and off; the converged
    frames it measured hold their fit, the others NaN."""
    gt, tel = straight_flight(200.0, 300.0, 1.2, 20, speed=8.0, yaw_rate=0.03, alt=150.0)
    frames = [(i, render(smap, CAM, gt.poses[i])) for i in range(20)]
    on = localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    off = localize_flight(smap, CAM, frames, tel, _cfg(label_fit_min=0.0), seed=0)
    assert np.array_equal(on.trajectory.poses, off.trajectory.poses)
    fit = np.array([r.label_fit for r in on.records])
    conv = on.trajectory.converged
    assert conv.sum() >= 3 and np.all(np.isnan(fit[~conv]))
    measured = np.flatnonzero(np.isfinite(fit))
    # every 3rd frame of each converged stretch, from its first
    edges = np.flatnonzero(np.diff(np.r_[0, conv.astype(int), 0]))
    expect = [s + k for s, e in zip(edges[::2], edges[1::2]) for k in range(0, e - s, 3)]
    assert measured.tolist() == expect and np.all(fit[measured] > 0.5)
    assert np.all(np.isnan([r.label_fit for r in off.records]))


def test_label_fit_settings_are_checked():
    for bad in ({"label_fit_min": 1.0}, {"label_fit_min": -0.1}, {"label_fit_tol_m": -1.0}, {"label_fit_every": 0}):
        with pytest.raises(ConfigError, match="convergence.label_fit_min / label_fit_tol_m / label_fit_every"):
            _cfg(**bad)


def test_a_claim_the_labels_do_not_back_is_withheld_while_they_do_not(smap, monkeypatch):
    """label_fit_withhold: a confirmed frame whose stretch's last LABEL_FIT_WINDOW label-fit measurements
    (LABEL_FIT_MIN_CHECKS at least) have a median below label_fit_min, the warning's condition, is reported
    not converged, and again converged once the median recovers; the poses, and the look-alike test behind
    them, are those of the warning alone (label_fit_withhold false)."""
    from localize.swapf.localizer import LABEL_FIT_WINDOW, Localizer

    n = 45
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.02, alt=150.0)
    frames = [(i, render(smap, CAM, gt.poses[i])) for i in range(n)]
    start, recover_m = gt.poses[0][:2], 8.0 * 24  # labels "fit" poorly for the first 24 frames' ground, then well
    monkeypatch.setattr(Localizer, "label_fit",
                        lambda self, pose, obs, tol: 0.05 if np.hypot(*(pose[:2] - start)) < recover_m else 0.9)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        withheld = localize_flight(smap, CAM, frames, tel, _cfg(), seed=0)
    said = [str(w.message) for w in caught if "barely fit the map" in str(w.message)]
    assert len(said) == 1 and "reported not converged while that median stays below convergence.label_fit_min" in said[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kept = localize_flight(smap, CAM, frames, tel, _cfg(label_fit_withhold=False), seed=0)
    said = [str(w.message) for w in caught if "barely fit the map" in str(w.message)]
    assert len(said) == 1 and said[0].endswith("so the confirmed pose may be wrong: the segmenter may not suit this "
                                               "imagery (compare its labels with the video, e.g. swapf run's label "
                                               "mosaic) or the map may not show this place; convergence.label_fit_min "
                                               "(0.2) sets this check")
    assert np.array_equal(withheld.trajectory.poses, kept.trajectory.poses)
    claimed, confirmed = withheld.trajectory.converged, kept.trajectory.converged
    fit = np.array([r.label_fit for r in withheld.records])
    assert np.array_equal(fit, np.array([r.label_fit for r in kept.records]), equal_nan=True)
    # the rule, from the measurements: within each confirmed stretch, the median of the last LABEL_FIT_WINDOW
    expect, fits = confirmed.copy(), []
    for i in range(n):
        if not confirmed[i]:
            fits = []
            continue
        if np.isfinite(fit[i]):
            fits = (fits + [fit[i]])[-LABEL_FIT_WINDOW:]
        expect[i] = not (len(fits) >= LABEL_FIT_MIN_CHECKS and np.median(fits) < 0.2)
    assert np.array_equal(claimed, expect)
    withheld_frames = np.flatnonzero(confirmed & ~claimed)
    assert np.flatnonzero([r.label_fit_withheld for r in withheld.records]).tolist() == withheld_frames.tolist()
    assert not any(r.label_fit_withheld for r in kept.records)
    assert withheld_frames.size >= 3 and claimed[withheld_frames[-1] + 1:].any(), (confirmed, claimed)
    # the frames before the check has its LABEL_FIT_MIN_CHECKS measurements keep their claim
    first = int(np.argmax(confirmed))
    assert claimed[first: first + 3 * (LABEL_FIT_MIN_CHECKS - 1)].all()


def test_the_withholding_starts_over_with_a_new_place(smap):
    """The misfit that withholds the claim is the stretch's: a re-localization or a jump (new_place), or an
    unconverged frame, clears it, also when the new stretch's first frame has no labels to measure."""
    gt, _ = straight_flight(200.0, 300.0, 1.2, 1, speed=8.0, alt=150.0)

    class Est:
        mean = gt.poses[0]

    online = OnlineLocalizer(smap, CAM, _cfg(label_fit_every=1), seed=0, has_alt=True)
    obs = _observe(online, np.roll(render(smap, CAM, gt.poses[0]), 60, axis=1))
    for how in ("new_place", "unconverged"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for k in range(LABEL_FIT_MIN_CHECKS):
                assert online._fit_low is False
                online._check_label_fit(Est, obs, True, k)
        assert online._fit_low is True
        if how == "new_place":
            online._check_label_fit(Est, None, True, 99, new_place=True)  # no labels on the new place's first frame
        else:
            online._check_label_fit(Est, obs, False, 99)
        assert online._fit_low is False, how


def test_without_the_look_alike_test_nothing_is_withheld(smap, monkeypatch):
    """convergence.enabled false: converged is the cluster test alone (the published settings' configs), so the
    labels' misfit warns but withholds nothing."""
    from localize.swapf.localizer import Localizer

    n = 24
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.02, alt=150.0)
    frames = [(i, render(smap, CAM, gt.poses[i])) for i in range(n)]
    monkeypatch.setattr(Localizer, "label_fit", lambda self, pose, obs, tol: 0.05)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = localize_flight(smap, CAM, frames, tel, _cfg(enabled=False), seed=0)
    said = [str(w.message) for w in caught if "barely fit the map" in str(w.message)]
    assert len(said) == 1 and said[0].endswith("convergence.label_fit_min (0.2) sets this check")
    assert res.trajectory.converged.sum() >= 3 * LABEL_FIT_MIN_CHECKS and not any(r.label_fit_withheld for r in res.records)


def test_a_flight_that_ends_withheld_says_so_in_its_summary(tmp_path, smap, monkeypatch):
    """metrics.json: frames_withheld counts them; ends_withheld says the flight ends on withheld frames (the
    confirmation was not lost: report.md words it so)."""
    from localize.formats import write_camera, write_label_frame, write_map, write_telemetry
    from localize.swapf.files import localize_from_files
    from localize.swapf.localizer import Localizer

    n = 30
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.02, alt=150.0)
    write_map(tmp_path / "map.png", smap)
    for i in range(n):
        write_label_frame(tmp_path / "labels", i, render(smap, CAM, gt.poses[i]))
    write_telemetry(tmp_path / "telemetry.csv", tel)
    write_camera(tmp_path / "camera.yaml", CAM)
    args = (tmp_path / "map.png", tmp_path / "labels", tmp_path / "telemetry.csv", tmp_path / "camera.yaml")
    right = localize_from_files(*args, tmp_path / "right", _cfg(), progress=False, plots=False, warn=lambda s: None)
    assert right["frames_withheld"] == 0 and right["ends_withheld"] is False
    monkeypatch.setattr(Localizer, "label_fit", lambda self, pose, obs, tol: 0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = localize_from_files(*args, tmp_path / "wrong", _cfg(), progress=False, plots=False, warn=lambda s: None)
    assert s["frames_withheld"] >= 5 and s["ends_withheld"] is True and s["ends_unconverged_at"] is not None
    diag = (tmp_path / "wrong" / "diagnostics.csv").read_text().splitlines()
    col = diag[0].split(",").index("label_fit_withheld")
    assert sum(int(r.split(",")[col]) for r in diag[1:]) == s["frames_withheld"]
