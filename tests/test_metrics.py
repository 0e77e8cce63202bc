"""localize.metrics against a trajectory worked out by hand."""

import math

import numpy as np
import pytest

from localize.formats import Trajectory
from localize.metrics import compute_metrics, position_errors

DEG = math.pi / 180


def _pair():
    """Truth at the origin for frames 0-5; estimates for frames 1-6 (common: 1-5) that are off in x by
    100, 6, 8, 12, 60 m, converged on frames 2, 4 and 5, with yaw 0, 359, 0, -2, 2 deg (truth 0) and
    altitude 100, 110, 100, 90, 105 m (truth 100), at t = frame / 2 s."""
    f = np.arange(6)
    gt = Trajectory(f, np.zeros(6), np.zeros(6), np.full(6, 100.0), np.zeros(6))
    fe = np.arange(1, 7)
    est = Trajectory(fe, np.array([100.0, 6, 8, 12, 60, 0]), np.zeros(6), np.array([100.0, 110, 100, 90, 105, 100]),
                     np.array([0, 359, 0, -2, 2, 0]) * DEG, t=fe / 2.0,
                     converged=np.array([False, True, False, True, True, True]))
    return est, gt


def test_metrics_by_hand():
    est, gt = _pair()
    m = compute_metrics(est, gt)
    assert m["frames"] == 5  # frames 1-5: est has no frame 0, gt no frame 6
    assert m["converged_fraction"] == pytest.approx(3 / 5)
    assert m["recall10_all"] == pytest.approx(2 / 5)  # 6 and 8 m
    assert (m["convergence_index"], m["convergence_frame"]) == (1, 2)
    assert m["convergence_time_s"] == pytest.approx(0.5)
    # from the first convergence on: errors 6, 8, 12, 60
    assert m["rmse_m"] == pytest.approx(31.0)  # sqrt((36 + 64 + 144 + 3600) / 4)
    assert m["median_m"] == pytest.approx(10.0) and m["max_error_m"] == pytest.approx(60.0)
    assert m["recall10"] == pytest.approx(0.5)
    assert m["yaw_rmse_deg"] == pytest.approx(1.5)  # 1 (359 wraps), 0, 2, 2
    assert m["alt_mae_m"] == pytest.approx(6.25) and m["alt_rel_error"] == pytest.approx(0.0625)
    assert m["converged_after_first"] == pytest.approx(0.75)
    assert m["converged_wrong_fraction"] == pytest.approx(1 / 3)  # 60 m > 5 x 10 m, of frames 2, 4, 5
    assert "ellipse95_coverage" not in m
    np.testing.assert_allclose(position_errors(est, gt), [100, 6, 8, 12, 60])


def test_convergence_is_the_filters_own_when_ground_truth_starts_later():
    est, gt = _pair()
    late = Trajectory(gt.frame[4:], gt.x[4:], gt.y[4:], gt.alt[4:], gt.yaw[4:])  # truth for frames 4, 5 only
    m = compute_metrics(est, late)
    assert (m["convergence_frame"], m["convergence_time_s"]) == (2, pytest.approx(0.5))  # not frame 4, 0 s
    assert m["frames"] == 2 and m["convergence_index"] == 0  # errors from frame 4 on: 12 and 60 m
    assert m["rmse_m"] == pytest.approx(math.sqrt((144 + 3600) / 2))
    no_t = Trajectory(est.frame, est.x, est.y, est.alt, est.yaw, converged=est.converged)
    assert compute_metrics(no_t, gt)["convergence_time_s"] is None  # frames are not seconds


def test_ellipse_coverage_by_hand():
    est, gt = _pair()
    cov = np.tile(9.0 * np.eye(2), (6, 1, 1))  # sigma 3 m: 6 m is inside (4 < 5.99), 12 m is not (16)
    cov[4] = 1000.0 * np.eye(2)  # frame 5: 60 m with sigma 31.6 m is inside (3.6)
    assert compute_metrics(est, gt, cov)["ellipse95_coverage"] == pytest.approx(2 / 3)
    cov[3] = np.nan  # a frame without a covariance is left out
    assert compute_metrics(est, gt, cov)["ellipse95_coverage"] == pytest.approx(1.0)


def test_never_converged_and_no_common_frame():
    est, gt = _pair()
    est.converged[:] = False
    m = compute_metrics(est, gt)
    assert m["convergence_index"] is None and m["rmse_m"] is None and m["recall10"] is None
    assert m["recall10_all"] == pytest.approx(2 / 5) and m["converged_wrong_fraction"] == 0.0
    far = Trajectory(np.arange(10, 12), np.zeros(2), np.zeros(2), np.full(2, 100.0), np.zeros(2))
    with pytest.raises(ValueError, match="share no frame"):
        compute_metrics(far, gt)


def test_plots_draw_single_frames_and_isolated_converged_frames(tmp_path, monkeypatch):
    """A one-point line is invisible: a one-frame flight, and a converged frame between unconverged ones,
    are drawn as markers."""
    import localize.plots as plots
    from localize.formats import SemanticMap, Trajectory

    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    smap = SemanticMap(np.zeros((50, 50), np.uint8), 1.0, ("ground",))
    one = Trajectory(np.array([0]), np.array([10.0]), np.array([10.0]), np.array([100.0]), np.array([0.0]),
                     t=np.array([0.0]), converged=np.array([True]))
    plots.plot_trajectory(tmp_path / "t.png", smap, one, one)
    plots.plot_errors(tmp_path / "e.png", one, one)
    assert all(any(ln.get_marker() == "o" for ln in ax.get_lines()) for ax in figs[0].axes[:1] + figs[1].axes)
    conv = np.array([False, True, False, False])
    four = Trajectory(np.arange(4), np.arange(4.0) + 5, np.full(4, 5.0), np.full(4, 100.0), np.zeros(4), converged=conv)
    figs.clear()
    plots.plot_trajectory(tmp_path / "t.png", smap, four, four)
    dots = [ln for ln in figs[0].axes[0].get_lines() if ln.get_marker() == "o"]
    assert len(dots) == 1 and list(dots[0].get_xdata()) == [6.0]


def test_trajectory_plot_names_the_map_classes_it_shows_and_the_start(tmp_path, monkeypatch):
    """The map's colours are explained: a legend of the classes present (and unknown), with the same
    colours the map is drawn in; the flight's first pose is marked."""
    import matplotlib.colors as mcolors

    import localize.plots as plots
    from localize.formats import SemanticMap, Trajectory
    from localize.taxonomy import IGNORE, palette

    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    labels = np.zeros((40, 60), np.uint8)
    labels[:, 30:] = 2  # no pixel of class 1
    labels[:5, :5] = IGNORE
    smap = SemanticMap(labels, 1.0, ("building", "ground", "road"))
    tr = Trajectory(np.arange(3), np.array([12.0, 20, 30]), np.array([8.0, 9, 10]), np.full(3, 100.0), np.zeros(3))
    plots.plot_trajectory(tmp_path / "t.png", smap, tr, tr)
    ax = figs[0].axes[0]
    legends = [a for a in ax.get_children() if a.__class__.__name__ == "Legend"]
    assert len(legends) == 1  # one legend beside the map: the lines, then the classes (two overlapped on a strip)
    lines = legends[0]
    texts = [t.get_text() for t in lines.get_texts()]
    names = texts[texts.index("map class:") + 1:]
    assert names == ["building", "road", "unknown"]
    pal = palette(smap.classes)
    for patch, i in zip(lines.get_patches()[-3:], [0, 2, IGNORE]):
        assert np.allclose(mcolors.to_rgb(patch.get_facecolor()), pal[i] / 255.0)
    assert lines.get_bbox_to_anchor().x0 > ax.bbox.x1  # anchored beside the map, not over the track
    start = [ln for ln in ax.get_lines() if ln.get_label() == "start"]
    assert len(start) == 1 and list(start[0].get_xdata()) == [12.0] and list(start[0].get_ydata()) == [8.0]
    key = dict(zip(texts, lines.legend_handles))["start"]
    assert key.get_markersize() == start[0].get_markersize()  # not blown up by the particles' marker scale


def test_metrics_with_truth_off_the_origin():
    from localize.formats import Trajectory
    from localize.metrics import compute_metrics, position_errors
    DEG = math.pi / 180
    f = np.arange(6)
    gt = Trajectory(f, np.full(6, 500.0), np.full(6, -300.0), np.full(6, 100.0), np.full(6, 1.0))
    fe = np.arange(1, 7)
    est = Trajectory(fe, 500.0 + np.array([100.0, 6, 8, 12, 60, 0]), np.full(6, -300.0),
                     np.array([100.0, 110, 100, 90, 105, 100]), 1.0 + np.array([0, 359, 0, -2, 2, 0]) * DEG,
                     t=fe / 2.0, converged=np.array([False, True, False, True, True, True]))
    m = compute_metrics(est, gt)
    assert m["rmse_m"] == pytest.approx(31.0) and m["yaw_rmse_deg"] == pytest.approx(1.5)
    np.testing.assert_allclose(position_errors(est, gt), [100, 6, 8, 12, 60])


def test_frames_without_an_estimate_are_left_out_and_counted():
    """A NaN pose (a frame never stepped) made the RMSE NaN and counted as a miss; now it has no error at all."""
    est, gt = _pair()
    est.x[3] = np.nan  # frame 4 (12 m off, converged)
    est.y[3] = np.nan
    m = compute_metrics(est, gt)
    assert m["frames"] == 4 and m["frames_without_estimate"] == 1
    assert m["rmse_m"] == pytest.approx(math.sqrt((36 + 64 + 3600) / 3))  # errors 6, 8, 60
    assert m["recall10"] == pytest.approx(2 / 3) and m["recall10_all"] == pytest.approx(2 / 4)
    assert compute_metrics(*_pair())["frames_without_estimate"] == 0
    est.x[:] = np.nan
    with pytest.raises(ValueError, match=r"no frame has both an estimate and ground truth \(5 frames in common have no estimate\)"):
        compute_metrics(est, gt)


def test_error_plot_shades_each_unconverged_frame_and_marks_the_first_convergence(tmp_path, monkeypatch):
    """Shading ran between unconverged frames' times (an unconverged frame alone got none, and each
    stretch ended a frame early); now every unconverged frame spans halfway to its neighbours."""
    import matplotlib.axes

    import localize.plots as plots
    from localize.formats import Trajectory

    spans, vlines = [], []
    monkeypatch.setattr(plots, "_save", lambda fig, path: None)
    real_bars, real_vline = matplotlib.axes.Axes.broken_barh, matplotlib.axes.Axes.axvline
    monkeypatch.setattr(matplotlib.axes.Axes, "broken_barh", lambda ax, xr, yr, **k: spans.append(
        [(a, a + w) for a, w in xr]) or real_bars(ax, xr, yr, **k))
    monkeypatch.setattr(matplotlib.axes.Axes, "axvline", lambda ax, x=0, **k: vlines.append(x) or real_vline(ax, x, **k))
    conv = np.array([False, False, True, False, True, True])
    n = conv.size
    est = Trajectory(np.arange(n), np.zeros(n), np.zeros(n), np.full(n, 100.0), np.zeros(n), t=np.arange(n) * 2.0,
                     converged=conv)
    plots.plot_errors(tmp_path / "e.png", est, est)
    assert spans == [[(-1.0, 3.0), (5.0, 7.0)]] * 3  # frames 0-1 and frame 3, on each of the three panels
    assert vlines == [4.0] * 3  # the first converged frame, t = 4 s


def test_error_plot_marks_the_filters_first_convergence_not_the_first_with_truth(tmp_path, monkeypatch):
    """Converged at frame 2 (then lapsed), ground truth from frame 4: the metrics count from frame 4 on,
    and the plot marked frame 6, the first converged frame with truth (review finding). It now marks the
    filter's own first convergence, at the truth's first frame when that comes later."""
    import matplotlib.axes

    import localize.plots as plots

    vlines = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: None)
    real = matplotlib.axes.Axes.axvline

    def spy(ax, x=0, **k):
        if k.get("label") == "first convergence":  # the first panel's line
            vlines.append(x)
        return real(ax, x, **k)

    monkeypatch.setattr(matplotlib.axes.Axes, "axvline", spy)
    f = np.arange(8)
    est = Trajectory(f, np.ones(8), np.zeros(8), np.full(8, 100.0), np.zeros(8), t=f * 1.0,
                     converged=np.array([0, 0, 1, 0, 0, 0, 1, 1], bool))
    gt = Trajectory(f[4:], np.zeros(4), np.zeros(4), np.full(4, 100.0), np.zeros(4))
    m = compute_metrics(est, gt)
    assert m["convergence_frame"] == 2 and gt.frame[m["convergence_index"]] == 4
    plots.plot_errors(tmp_path / "e.png", est, gt)
    assert vlines == [4.0]
    vlines.clear()
    plots.plot_errors(tmp_path / "e.png", est, est)  # truth on every frame: at frame 2 itself
    assert vlines == [2.0]
    vlines.clear()
    plots.plot_errors(tmp_path / "e.png", est, Trajectory(f[:2], np.zeros(2), np.zeros(2), np.full(2, 100.0), np.zeros(2)))
    assert vlines == []  # converged only after the truth ends: no line off the plotted range


def test_wrong_threshold_is_its_own_and_converged_may_be_zeros_and_ones():
    """'Confidently wrong' is more than 50 m off whatever the Recall radius (it was 5 x recall_m); a
    converged column of 0/1 integers or floats (a CSV read by another tool) is a mask, not indices."""
    f = np.arange(8)
    gt = Trajectory(f, np.zeros(8), np.zeros(8), np.full(8, 100.0), np.zeros(8))
    off = Trajectory(f, np.full(8, 30.0), np.zeros(8), np.full(8, 100.0), np.zeros(8), converged=np.ones(8, bool))
    assert compute_metrics(off, gt)["converged_wrong_fraction"] == 0.0
    assert compute_metrics(off, gt, recall_m=5.0)["converged_wrong_fraction"] == 0.0
    assert compute_metrics(off, gt, wrong_m=20.0)["converged_wrong_fraction"] == 1.0
    x = np.array([0, 0, 60, 60, 0, 0, 0, 0], float)
    mask = np.array([0, 1, 1, 0, 1, 1, 0, 0])
    want = compute_metrics(Trajectory(f, x, np.zeros(8), np.full(8, 100.0), np.zeros(8), converged=mask.astype(bool)), gt)
    for conv in (mask, mask.astype(float)):
        got = compute_metrics(Trajectory(f, x, np.zeros(8), np.full(8, 100.0), np.zeros(8), converged=conv), gt)
        assert got == want and got["converged_wrong_fraction"] == pytest.approx(1 / 4)


def test_read_poses_names_the_line_of_the_bad_row(tmp_path):
    """Blank lines before a bad row: the error named line 3 for a row on line 6."""
    from localize.formats import FormatError, read_poses

    p = tmp_path / "poses.csv"
    p.write_text("frame,t,x,y,alt,yaw,std_xy,converged\n0,0,1,2,100,0,1,1\n\n\n1,1,1,2,100,0,1,0\n2,2,1,2,100,0,1,2\n")
    with pytest.raises(FormatError, match=r"poses\.csv: line 6, column 'converged': 2, expected 0 or 1"):
        read_poses(p)


def test_frames_out_of_order_or_twice_are_refused_and_time_counts_from_the_first_step():
    """Frames must increase (each once): a duplicate was scored once without a word, and the first
    convergence was taken in row order. The convergence time counts from the filter's first frame with
    an estimate (frames before it were never stepped), not from the first telemetry row."""
    est, gt = _pair()
    swapped = Trajectory(est.frame[[1, 0, 2, 3, 4, 5]], est.x, est.y, est.alt, est.yaw, t=est.t, converged=est.converged)
    with pytest.raises(ValueError, match=r"estimate: frame 1 follows frame 2; expected frame numbers in increasing order"):
        compute_metrics(swapped, gt)
    twice = Trajectory(np.array([0, 1, 1, 2, 3, 4]), gt.x, gt.y, gt.alt, gt.yaw)
    with pytest.raises(ValueError, match=r"ground truth: frame 1 follows frame 1"):
        compute_metrics(est, twice)
    est.x[0] = est.y[0] = np.nan  # frame 1 never stepped: the filter starts at frame 2 (t = 1.0 s) and converges there
    assert compute_metrics(est, gt)["convergence_time_s"] == pytest.approx(0.0)


def test_covariances_are_one_per_frame_and_a_singular_one_has_no_ellipse():
    est, gt = _pair()
    with pytest.raises(ValueError, match=r"covariances: 5 of them for 6 estimated frames"):
        compute_metrics(est, gt, np.tile(np.eye(2), (5, 1, 1)))
    cov = np.tile(9.0 * np.eye(2), (6, 1, 1))
    cov[1] = 0.0  # frame 2 (converged): singular, left out instead of a LinAlgError after the whole run
    assert compute_metrics(est, gt, cov)["ellipse95_coverage"] == pytest.approx(0.0)  # frames 4, 5: 12 and 60 m out


def test_metrics_json_is_strict_json():
    import json

    from localize.formats import json_text

    text = json_text({"a": float("nan"), "b": [np.float32(1.5), np.inf], "c": {"d": np.int64(3), "e": np.bool_(True)}})
    assert json.loads(text) == {"a": None, "b": [1.5, None], "c": {"d": 3, "e": True}}
    assert "NaN" not in text and "Infinity" not in text


def test_trajectory_plot_keeps_a_thinned_map_in_place(tmp_path, monkeypatch):
    """A map thinned for the plot (every step-th pixel) whose size is not a multiple of the step was
    squeezed into the map's extent, shifting its features by up to a cell at the far edges."""
    import localize.plots as plots
    from localize.formats import SemanticMap

    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    smap = SemanticMap(np.zeros((40, 61), np.uint8), 0.5, ("building",))
    tr = Trajectory(np.arange(2), np.array([5.0, 6.0]), np.array([5.0, 6.0]), np.full(2, 100.0), np.zeros(2))
    plots.plot_trajectory(tmp_path / "t.png", smap, tr, max_side=30)  # step 3: 21 x 14 cells of 1.5 m
    ax = figs[0].axes[0]
    assert ax.images[0].get_extent() == pytest.approx([0, 31.5, 21.0, 0])
    assert ax.get_xlim() == pytest.approx((0, 30.5)) and ax.get_ylim() == pytest.approx((20.0, 0))
    # each cell shows its block's centre pixel, not its first (a shift of (step - 1) / 2 pixels)
    lab = np.zeros((40, 61), np.uint8)
    lab[:, 31:] = 1  # the class edge at x = 15.5 m: the cell of columns 30-32 (centre 31) is class 1
    figs.clear()
    plots.plot_trajectory(tmp_path / "t.png", SemanticMap(lab, 0.5, ("building", "road")), tr, max_side=30)
    shown = np.asarray(figs[0].axes[0].images[0].get_array())[0, :, :3]
    road = np.flatnonzero(np.any(shown != shown[0], axis=1))
    assert road[0] == 10 and road[-1] == 20  # cells 10-20 (columns 30-60), not 11-20 (the first pixel, 33)


def test_a_frame_missing_only_yaw_or_altitude_or_a_flag_without_a_pose_is_handled():
    """A converged flag on a frame without an estimate claims nothing; a frame with a position but no yaw
    (or altitude) leaves out only that statistic; a truth altitude of 0 (an AUV's) has no relative error;
    truth without a position and times running backwards are errors, not NaN or negative results."""
    est, gt = _pair()
    ref = compute_metrics(est, gt)
    est.x[0] = est.y[0] = est.alt[0] = est.yaw[0] = np.nan
    est.converged[0] = True  # frame 1: no estimate, flagged converged
    m = compute_metrics(est, gt)
    assert (m["convergence_frame"], m["convergence_time_s"]) == (2, 0.0)  # from frame 2, the first step
    assert m["rmse_m"] == pytest.approx(ref["rmse_m"])
    est, gt = _pair()
    est.yaw[1] = np.nan  # frame 2 (359 deg) has a position but no yaw
    m = compute_metrics(est, gt)
    assert m["rmse_m"] == pytest.approx(ref["rmse_m"])
    assert m["yaw_rmse_deg"] == pytest.approx(math.sqrt(8 / 3))  # 0, 2, 2
    est.alt[:] = np.nan
    assert compute_metrics(est, gt)["alt_mae_m"] is None
    est, gt = _pair()
    gt.alt[:] = 0.0
    m = compute_metrics(est, gt)
    assert m["alt_rel_error"] is None and m["alt_mae_m"] is not None and math.isfinite(m["alt_mae_m"])
    est, gt = _pair()
    gt.x[3] = np.nan
    with pytest.raises(ValueError, match="ground truth: frame 3 has no finite x, y"):
        compute_metrics(est, gt)
    est, gt = _pair()
    est.t[1] = -1.0
    with pytest.raises(ValueError, match="estimate: t -1 s at frame 2 is not after t 0.5 s at frame 1"):
        compute_metrics(est, gt)
    est, gt = _pair()
    est.t[4] = 1.0  # later on: frame 5 back at 1 s
    with pytest.raises(ValueError, match="estimate: t 1 s at frame 5 is not after t 2 s at frame 4"):
        compute_metrics(est, gt)


def test_read_poses_refuses_converged_without_an_estimate(tmp_path):
    from localize.formats import FormatError, read_poses

    p = tmp_path / "poses.csv"
    p.write_text("frame,t,x,y,alt,yaw,std_xy,converged\n0,0,1,2,100,0,1,1\n1,1,nan,nan,nan,nan,nan,1\n")
    with pytest.raises(FormatError, match=r"line 3, column 'converged'.*0 on a frame without an estimate"):
        read_poses(p)


def test_plots_leave_the_callers_matplotlib_backend_and_figures_alone(tmp_path):
    """The plot functions called matplotlib.use("Agg") and pyplot: in a notebook, a call switched the
    inline backend off. They now draw on their own Figure objects."""
    import matplotlib
    import matplotlib.pyplot as plt

    import localize.plots as plots
    from localize.formats import SemanticMap, Trajectory

    before = matplotlib.get_backend()
    matplotlib.use("pdf")
    try:
        plt.figure()  # the caller's figure
        n = 4
        tr = Trajectory(np.arange(n), np.arange(n) * 5.0, np.arange(n) * 3.0, np.full(n, 100.0), np.zeros(n),
                        t=np.arange(n) * 1.0, converged=np.array([False, True, True, True]))
        plots.plot_trajectory(tmp_path / "t.png", SemanticMap(np.zeros((30, 40), np.uint8), 1.0, ("ground",)), tr, tr)
        plots.plot_errors(tmp_path / "e.png", tr, tr)
        assert matplotlib.get_backend() == "pdf" and plt.get_fignums() == [1]
        assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "e.png").stat().st_size
    finally:
        plt.close("all")
        matplotlib.use(before)
