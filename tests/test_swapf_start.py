"""SWA-PF's start prior (init.start_*): where the flight starts, e.g. the last GNSS fix before it was lost."""

import math

import numpy as np
import pytest

from localize.camera import integrate_odometry
from localize.formats import Camera, SemanticMap, wrap_angle
from localize.metrics import compute_metrics
from localize.schema import ConfigError, from_dict
from localize.swapf.config import LocalizeConfig
from localize.swapf.localizer import Localizer, OnlineLocalizer, localize_flight
from scene import block_map, render, straight_flight

CAM = Camera(160, 160, 60.0)


@pytest.fixture(scope="module")
def smap():
    return block_map(500, 700, seed=3, n_blocks=500)


def _cfg(**init):
    return from_dict(LocalizeConfig, {"filter": {"n_particles": 3000}, "observation": {"n_samples": 512}, "init": init})


def _flight(smap, n=25):
    gt, tel = straight_flight(200.0, 300.0, 1.2, n, speed=8.0, yaw_rate=0.03, alt=150.0)
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        lab = render(smap, CAM, gt.poses[i])
        flip = rng.random(lab.shape) < 0.05
        lab[flip] = rng.integers(0, 7, flip.sum())
        frames.append((i, lab))
    return gt, tel, frames


@pytest.mark.parametrize("init, message", [
    ({"start_xy_m": [1.0, 2.0], "start_lonlat": [55.0, 25.0]}, r"init.start_xy_m and init.start_lonlat: got both"),
    ({"start_xy_m": [1.0]}, r"init.start_xy_m: got \[1.0\], expected two finite numbers \[x, y\] in map metres"),
    ({"start_lonlat": [25.0, 155.0]}, r"init.start_lonlat: .* expected \[lon, lat\] with lon in \[-180, 180\] and lat"),
    ({"start_xy_m": [1.0, 2.0], "start_sigma_m": 0.0}, r"init.start_sigma_m: got 0.0, expected a positive number"),
    ({"start_yaw_deg": 10.0, "start_sigma_yaw_deg": -1.0}, r"init.start_sigma_yaw_deg: got -1.0"),
    ({"start_xy_m": [1.0, 2.0], "start_fraction": 0.0}, r"init.start_fraction: got 0.0, expected \(0, 1\]"),
    ({"start_yaw_deg": float("nan")}, r"init.start_yaw_deg: got nan, expected float or null"),
])
def test_start_prior_settings_are_checked(init, message):
    with pytest.raises(ConfigError, match=message):
        _cfg(**init)


@pytest.mark.parametrize("value", [[1.0, "x"], (1.0, None), 5.0, [1.0, True]])
def test_start_values_from_python_are_checked_too(value):
    """The schema checks a file's types; the Python API hands values straight to validate()."""
    from localize.swapf.config import InitConfig

    with pytest.raises(ConfigError, match=r"init.start_xy_m: got .*, expected two finite numbers"):
        InitConfig(start_xy_m=value).validate()


def test_a_start_off_the_map_or_in_degrees_on_a_plain_map_is_a_clear_error(smap):
    with pytest.raises(ValueError, match=r"init.start_xy_m: \[800.0, 10.0\] is off the map, expected x in \[0, 700\] "
                                         r"and y in \[0, 500\] m"):
        Localizer(smap, CAM, _cfg(start_xy_m=[800.0, 10.0]), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"init.start_lonlat: \[55.0, 25.0\], but the map is not georeferenced .* "
                                         r"init.start_xy_m"):
        Localizer(smap, CAM, _cfg(start_lonlat=[55.0, 25.0]), np.random.default_rng(0))


def _noise_free(cfg):
    """The motion model without noise: the start prior then does not widen on the way."""
    for k in vars(cfg.motion):
        if k.startswith("sigma"):
            setattr(cfg.motion, k, 0.0)
    return cfg


def test_prior_poses_are_the_start_carried_by_the_odometry_in_each_heading(smap):
    """A pose drawn from the prior is where its start (position and heading) leads with the flight's own
    body velocities and turns: with a known heading, one point; with an unknown one, a circle."""
    vx, vy, yr, dt = [10.0, 10.0, 8.0], [0.0, 2.0, 0.0], [0.1, 0.0, -0.2], [1.0, 1.0, 1.5]
    loc = Localizer(smap, CAM, _noise_free(_cfg(start_xy_m=[300.0, 250.0], start_sigma_m=1e-6, start_yaw_deg=30.0,
                                                start_sigma_yaw_deg=1e-6)), np.random.default_rng(0))
    for k in range(3):
        loc.move_start(vx[k], vy[k], yr[k], dt[k])
    xs, ys, ws = integrate_odometry(300.0, 250.0, math.radians(30.0), vx, vy, yr, dt)
    p = loc.prior_poses(50, np.random.default_rng(1), None)
    np.testing.assert_allclose(p[:, 0], xs[-1], atol=1e-4)
    np.testing.assert_allclose(p[:, 1], ys[-1], atol=1e-4)
    np.testing.assert_allclose(p[:, 3], ws[-1], atol=1e-6)
    free = Localizer(smap, CAM, _noise_free(_cfg(start_xy_m=[300.0, 250.0], start_sigma_m=1e-6)), np.random.default_rng(0))
    for k in range(3):
        free.move_start(vx[k], vy[k], yr[k], dt[k])
    q = free.prior_poses(400, np.random.default_rng(1), None)
    r = np.hypot(q[:, 0] - 300.0, q[:, 1] - 250.0)
    np.testing.assert_allclose(r, math.hypot(xs[-1] - 300.0, ys[-1] - 250.0), atol=1e-4)  # every heading, one radius
    assert np.ptp(np.arctan2(q[:, 1] - 250.0, q[:, 0] - 300.0)) > 6.0
    for pose in q[:5]:  # each one consistent: its start heading, carried along, gives its position
        yaw0 = pose[3] - (ws[-1] - ws[0])  # the flight turned by ws[-1] - ws[0]
        x1, y1, _ = integrate_odometry(300.0, 250.0, yaw0, vx, vy, yr, dt)
        assert x1[-1] == pytest.approx(pose[0], abs=1e-4) and y1[-1] == pytest.approx(pose[1], abs=1e-4)


def test_the_prior_widens_with_the_motion_noise_since_the_start(smap):
    """The odometry drifts: after k steps the prior's position variance is the start's plus k steps of
    the motion model's per-axis variance, and its heading's likewise; the poses drawn and the track
    search's prior follow it."""
    cfg = _cfg(start_xy_m=[300.0, 250.0], start_sigma_m=5.0, start_yaw_deg=30.0, start_sigma_yaw_deg=2.0)
    loc = Localizer(smap, CAM, cfg, np.random.default_rng(0))
    assert loc.prior_sigmas() == pytest.approx((5.0, math.radians(2.0)))
    s_xy, s_yaw = cfg.motion.step_sigmas(10.0, 1.0)
    assert s_xy > 0.5 and s_yaw > 0.005  # the defaults: 0.76 m and 0.011 rad a step at 10 m/s
    for _ in range(20):
        loc.move_start(10.0, 0.0, 0.0, 1.0)
    sd_xy, sd_yaw = loc.prior_sigmas()
    assert sd_xy == pytest.approx(math.sqrt(25.0 + 20 * s_xy ** 2))
    assert sd_yaw == pytest.approx(math.sqrt(math.radians(2.0) ** 2 + 20 * s_yaw ** 2))
    p = loc.prior_poses(20000, np.random.default_rng(1), None)
    assert np.std(wrap_angle(p[:, 3] - math.radians(30.0))) == pytest.approx(sd_yaw, rel=0.03)
    # 200 m flown along the start heading: the heading's spread turns it, the position's adds to it
    along = (p[:, 0] - 300.0) * math.sin(math.radians(30.0)) - (p[:, 1] - 250.0) * math.cos(math.radians(30.0))
    across = (p[:, 0] - 300.0) * math.cos(math.radians(30.0)) + (p[:, 1] - 250.0) * math.sin(math.radians(30.0))
    assert np.mean(along) == pytest.approx(200.0, rel=0.01)
    assert np.std(across) == pytest.approx(math.hypot(sd_xy, 200.0 * sd_yaw), rel=0.05)


def test_the_first_cloud_gathers_at_the_start_and_the_prior_ends_with_the_first_confirmation(smap):
    gt, tel, frames = _flight(smap, n=25)
    start = [float(gt.x[0]) + 20.0, float(gt.y[0]) - 15.0]
    blank = np.full((CAM.height, CAM.width), 255, np.uint8)  # no labels: the first cloud is the proposal itself
    for cfg, lo, hi in ((_cfg(start_xy_m=start, start_sigma_m=25.0), 0.88, 1.0), (_cfg(), 0.0, 0.2)):
        loc = Localizer(smap, CAM, cfg, np.random.default_rng(0))
        loc.start(blank)
        s = loc.pf.particles.states
        assert lo <= np.mean(np.hypot(s[:, 0] - start[0], s[:, 1] - start[1]) < 75.0) <= hi  # 3 sigma
    online = OnlineLocalizer(smap, CAM, _cfg(start_xy_m=start, start_sigma_m=25.0), np.random.default_rng(0))
    r = online.step(frames[0][1], tel.t[0], tel.vx[0], tel.vy[0], tel.yaw_rate[0])
    assert online.localizer.prior_active
    confirmed_at = 0 if r.converged else None
    for i in range(1, len(frames)):
        r = online.step(frames[i][1], tel.t[i], tel.vx[i], tel.vy[i], tel.yaw_rate[i])
        assert online.localizer.prior_active == (confirmed_at is None and not r.converged)
        if r.converged and confirmed_at is None:
            confirmed_at = i
    assert confirmed_at is not None and confirmed_at <= 10
    assert math.hypot(r.pose[0] - gt.x[-1], r.pose[1] - gt.y[-1]) < 5.0


def test_a_wrong_start_is_outvoted_by_the_frames(smap):
    """A start 370 m from the truth: the share of fresh poses drawn over the whole map finds the vehicle,
    and no frame claims the wrong place."""
    gt, tel, frames = _flight(smap, n=40)
    res = localize_flight(smap, CAM, frames, tel, _cfg(start_xy_m=[560.0, 120.0], start_sigma_m=20.0), seed=0)
    m = compute_metrics(res.trajectory, gt, res.covariances)
    assert m["convergence_index"] is not None and m["convergence_index"] < 35
    assert m["converged_wrong_fraction"] == 0.0 and m["recall10"] > 0.9


def test_the_same_seed_gives_the_same_trajectory_with_a_start_prior(smap):
    gt, tel, frames = _flight(smap, n=8)
    cfg = dict(start_xy_m=[210.0, 290.0], start_yaw_deg=70.0)
    a = localize_flight(smap, CAM, frames, tel, _cfg(**cfg), seed=4).trajectory
    b = localize_flight(smap, CAM, frames, tel, _cfg(**cfg), seed=4).trajectory
    assert np.array_equal(np.stack([a.x, a.y, a.yaw]), np.stack([b.x, b.y, b.yaw]))


def test_start_lonlat_goes_through_the_map_georeference(smap):
    pytest.importorskip("pyproj")
    from localize.geojson import from_lonlat, to_lonlat

    # UTM 40N around Dubai, 1 m pixels, the grid slightly rotated
    c, s = math.sqrt(1 - 0.02**2), 0.02
    geo = SemanticMap(smap.labels, 1.0, smap.classes, crs="EPSG:32640", geotransform=(330000.0, c, s, 2780000.0, s, -c))
    lon, lat = to_lonlat(geo, np.array([412.5]), np.array([233.25]))
    assert from_lonlat(geo, float(lon[0]), float(lat[0])) == pytest.approx((412.5, 233.25), abs=1e-6)
    loc = Localizer(geo, CAM, _cfg(start_lonlat=[float(lon[0]), float(lat[0])]), np.random.default_rng(0))
    np.testing.assert_allclose(loc.start_xy, [412.5, 233.25], atol=1e-6)
    with pytest.raises(ValueError, match=r"init.start_lonlat: \(lon, lat\) \[.*\] = map \(x, y\) \(.*\) m is off the map"):
        Localizer(geo, CAM, _cfg(start_lonlat=[56.0, 25.0]), np.random.default_rng(0))


def test_cli_start_options(tmp_path, smap, capsys):
    """--start X,Y[,YAW] and --start-sigma set the prior (config.yaml records it); bad values are usage errors."""
    import yaml

    from localize.formats import write_camera, write_label_frame, write_map, write_telemetry
    from pipelines.cli import main

    gt, tel, frames = _flight(smap, n=4)
    write_map(tmp_path / "map.png", smap)
    for i, lab in frames:
        write_label_frame(tmp_path / "labels", i, lab)
    write_telemetry(tmp_path / "telemetry.csv", tel)
    write_camera(tmp_path / "camera.yaml", CAM)
    args = ["localize", "--map", str(tmp_path / "map.png"), "--labels", str(tmp_path / "labels"), "--telemetry",
            str(tmp_path / "telemetry.csv"), "--camera", str(tmp_path / "camera.yaml"), "--quiet", "--no-plots",
            "--set", "filter.n_particles=500"]
    assert main(args + ["--out", str(tmp_path / "o"), "--start", "210,290,45", "--start-sigma", "12,5"]) == 0
    ic = yaml.safe_load((tmp_path / "o" / "config.yaml").read_text())["init"]
    assert (ic["start_xy_m"], ic["start_yaw_deg"], ic["start_sigma_m"], ic["start_sigma_yaw_deg"]) == ([210.0, 290.0], 45.0, 12.0, 5.0)
    capsys.readouterr()
    for bad, says in ((["--start", "210"], "--start: got '210', expected X,Y or X,Y,YAW_DEG"),
                      (["--start", "900,10"], "init.start_xy_m: [900.0, 10.0] is off the map"),
                      (["--start-lonlat", "55,25"], "init.start_lonlat: [55.0, 25.0], but the map is not georeferenced"),
                      # a value with a leading minus is a value, not an option (a west longitude)
                      (["--start-lonlat", "-122.4,37.8"], "init.start_lonlat: [-122.4, 37.8], but the map is not"),
                      (["--start", "-5,10"], "init.start_xy_m: [-5.0, 10.0] is off the map"),
                      (["--start-lon", "-122.4,37.8"], "init.start_lonlat: [-122.4, 37.8], but the map is not"),
                      (["--start", "1,2", "--start-sigma", "0"], "--start / --start-lonlat / --start-sigma: init.start_sigma_m: got 0.0"),
                      (["--start-sigma", "5"], "--start-sigma: given without a start, expected --start or --start-lonlat")):
        try:
            rc = main(args + ["--out", str(tmp_path / "bad")] + bad)
        except SystemExit as e:  # argparse's usage error
            rc = e.code
        assert rc == 2 and says in capsys.readouterr().err, bad
    assert not (tmp_path / "bad").exists()


def test_fresh_poses_and_look_alike_probes_follow_the_prior_until_it_ends(smap):
    """While the prior holds, start_fraction of every fresh pose (reseeding, recovery) and every
    look-alike probe lie where it puts the vehicle; once it ends, both cover the whole map again."""
    gt, tel, frames = _flight(smap, n=2)
    start = np.array([450.0, 250.0])
    loc = Localizer(smap, CAM, _cfg(start_xy_m=start.tolist(), start_sigma_m=30.0, start_fraction=1.0),
                    np.random.default_rng(0))
    obs = loc.start(frames[0][1])

    def within(poses, r=150.0):  # 5 sigma
        return np.mean(np.hypot(poses[:, 0] - start[0], poses[:, 1] - start[1]) < r)

    rng = np.random.default_rng(1)
    assert within(loc.fresh_poses(2000, rng, obs)) == 1.0
    e = loc.pf.estimate(rng)
    loc.probe_margin(e, obs, rng)
    assert loc.rivals() is not None and within(loc.rivals()) == 1.0
    loc.prior_active = False  # what the first confirmation does
    assert within(loc.fresh_poses(2000, rng, obs)) < 0.5
    loc.reset_rivals()
    loc.probe_margin(e, obs, rng)
    assert within(loc.rivals()) < 1.0


def test_each_step_carries_the_start_to_its_own_frame_before_drawing_fresh_poses(smap, monkeypatch):
    """The filter step redraws poses for the frame it weighs: the start must be carried there first."""
    gt, tel, frames = _flight(smap, n=3)
    online = OnlineLocalizer(smap, CAM, _cfg(start_xy_m=[200.0, 300.0]), np.random.default_rng(0))
    loc, calls = online.localizer, []
    move, step = loc.move_start, loc.pf.step
    monkeypatch.setattr(loc, "move_start", lambda *a: (calls.append("move_start"), move(*a))[1])
    monkeypatch.setattr(loc.pf, "step", lambda *a, **k: (calls.append("step"), step(*a, **k))[1])
    for i in range(3):
        online.step(frames[i][1], tel.t[i], tel.vx[i], tel.vy[i], tel.yaw_rate[i])
    assert calls == ["move_start", "step", "move_start", "step"]


def test_the_track_search_starts_from_the_prior_too(smap):
    """The track search's hypotheses start with the prior's log-probability: highest for the cell and
    heading whose track, undone, begins at the start; None without a prior or once it has ended."""
    from localize.camera import integrate_odometry

    cfg = _cfg(start_xy_m=[300.0, 250.0], start_sigma_m=10.0, start_yaw_deg=90.0, start_sigma_yaw_deg=5.0)
    cfg.search.enabled = True
    loc = Localizer(smap, CAM, cfg, np.random.default_rng(0), has_alt=True)
    for _ in range(4):
        loc.move_start(10.0, 0.0, 0.05, 1.0)
    xs, ys, ws = integrate_odometry(300.0, 250.0, math.radians(90.0), [10.0] * 4, [0.0] * 4, [0.05] * 4, [1.0] * 4)
    lp = loc.search_log_prior()
    s = loc.search
    assert lp.shape == (s.yaw0.size, s.hg, s.wg) and lp.max() == 0.0
    j, r, q = np.unravel_index(int(np.argmax(lp)), lp.shape)
    assert abs(float(wrap_angle(s.yaw0[j] - ws[-1]))) <= np.pi / s.yaw0.size + 1e-9  # the nearest heading bin
    assert abs((q + 0.5) * s.cell_m - xs[-1]) <= s.cell_m and abs((r + 0.5) * s.cell_m - ys[-1]) <= s.cell_m
    # far from it only the 10 % spread over the whole map and every heading: log(0.1 / (A 2 pi)) against the
    # start's peak log(0.9 / (2 pi sigma^2 sqrt(2 pi) sigma_yaw)), 11.9 nats, less the cell's and bin's offsets
    assert -11.9 <= lp.min() < -10.5 and np.mean(lp < -10.5) > 0.99
    loc.prior_active = False
    assert loc.search_log_prior() is None
    loc2 = Localizer(smap, CAM, _cfg(), np.random.default_rng(0), has_alt=True)
    assert loc2.search_log_prior() is None
