"""AUV Monte Carlo: convergence of both variants, determinism, configs and the CLI."""

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from localize.auv.sim import (AuvSimConfig, build_world, plan_trajectory, run_monte_carlo,
                              simulate_run)
from localize.camera import integrate_odometry
from localize.formats import FormatError
from localize.schema import ConfigError, apply_overrides, from_dict, load_config

SHORT = ["trajectory.max_steps=45", "filter.n_particles=300", "runs=2"]


def cfg_of(*overrides):
    return from_dict(AuvSimConfig, apply_overrides({}, list(SHORT) + list(overrides)), "<test>")


@pytest.fixture(scope="module")
def short_result():
    cfg = cfg_of()
    return cfg, run_monte_carlo(cfg)


def test_trajectory_follows_the_motion_convention():
    t = plan_trajectory(AuvSimConfig().trajectory, 50, 50)
    x, y, w = integrate_odometry(*t.poses[0], t.controls[:, 0], t.controls[:, 1], t.controls[:, 2], np.full(t.n_steps, t.dt))
    np.testing.assert_allclose(np.c_[x, y], t.poses[:, :2], atol=1e-9)
    assert 100 <= t.n_steps < AuvSimConfig().trajectory.max_steps  # it finished the pattern
    assert np.all((t.poses[:, :2] > 0) & (t.poses[:, :2] < 50))


def test_both_variants_converge_on_a_short_run(short_result):
    cfg, res = short_result
    for v in ("semantic", "geometric"):
        for r in res.runs[v]:
            assert r.final_error < 0.3, (v, r.final_error)
            assert r.converged[-1] and r.final_converged and r.truth_in_ellipse
            assert r.fit_z > -cfg.fit_z_min and r.fit_time_s > 0
            # started from a 1.5 m prior: the error shrinks
            assert r.error[-10:].mean() < 0.5 * cfg.init_sigma_xy
            assert r.variance[-1] < 0.1 * 2 * cfg.init_sigma_xy**2  # the prior's x+y variance


def test_a_compact_cloud_on_a_wrong_place_is_not_called_converged():
    """A uniform prior in a 15 m arena of 3 objects: some runs end compact but metres off. The estimator's
    compactness called them converged; the end-of-run fit test (their last observations, scored at the
    estimate, against what the sensor model expects there) does not. The right runs keep the claim."""
    cfg = cfg_of("arena.size_x=15", "arena.size_y=15", "arena.n_objects=3", "trajectory.kind=loop",
                 "trajectory.margin=3", "init=uniform", "arena.path_clearance=1.0", "trajectory.max_steps=400",
                 "filter.n_particles=500")
    world = build_world(cfg)
    rs = [simulate_run(world, cfg, "semantic", r) for r in range(5)]
    wrong = [r for r in rs if r.final_error > 2.0]
    right = [r for r in rs if r.final_error < 0.5]
    assert wrong and right  # the case this test is about occurs (runs 1 and 3), and so does the other
    assert all(r.converged[-1] for r in wrong)  # what the estimator alone claims
    assert not any(r.final_converged for r in wrong) and all(r.fit_z < -cfg.fit_z_min for r in wrong)
    assert all(r.final_converged and r.truth_in_ellipse for r in right)
    off = replace(cfg, fit_window=0)  # the test off: compactness alone, as before
    r1 = simulate_run(world, off, "semantic", rs.index(wrong[0]))
    assert r1.final_converged and np.isnan(r1.fit_z) and r1.final_error == wrong[0].final_error


def test_same_seed_same_results_other_seed_differs(short_result):
    cfg, res = short_result
    world = build_world(cfg)
    for v in ("semantic", "geometric"):
        again = simulate_run(world, cfg, v, 1)
        np.testing.assert_array_equal(again.error, res.runs[v][1].error)
        np.testing.assert_array_equal(again.variance, res.runs[v][1].variance)
    other = simulate_run(build_world(cfg_of("seed=5")), cfg_of("seed=5"), "semantic", 1)
    assert not np.array_equal(other.error, res.runs["semantic"][1].error)


def test_summary_fields(short_result):
    cfg, res = short_result
    s = res.summary()
    assert s["n_runs"] == 2 and s["n_steps"] == 45
    for v in ("semantic", "geometric"):
        d = s["variants"][v]
        assert len(d["error_over_time_mean_m"]) == 45
        assert d["mean_final_error_m"] == pytest.approx(np.mean([r.final_error for r in res.runs[v]]))
    t = {v: np.mean([r.time_s for r in res.runs[v]]) for v in ("semantic", "geometric")}
    assert s["variants"]["semantic"]["mean_time_per_run_s"] == pytest.approx(t["semantic"])
    assert s["speed_ratio_semantic_over_geometric"] == pytest.approx(t["geometric"] / t["semantic"])
    sem, geo = s["variants"]["semantic"], s["variants"]["geometric"]
    assert s["final_error_diff_m"] == pytest.approx(sem["mean_final_error_m"] - geo["mean_final_error_m"])
    d = [a.final_error - b.final_error for a, b in zip(res.runs["semantic"], res.runs["geometric"])]
    assert s["final_error_diff_se_m"] == pytest.approx(np.std(d, ddof=1) / np.sqrt(len(d)))
    # hand-set times and errors, against numbers worked out by hand (not the same formula again)
    import copy

    fake = copy.deepcopy(res)
    for v, times, finals in (("semantic", (1.0, 3.0), (0.1, 0.3)), ("geometric", (10.0, 14.0), (0.2, 0.6))):
        for r, t, f in zip(fake.runs[v], times, finals):
            r.time_s = t
            r.error[-1] = f
    h = fake.summary()
    assert h["variants"]["semantic"]["mean_time_per_run_s"] == pytest.approx(2.0)
    assert h["speed_ratio_semantic_over_geometric"] == pytest.approx(6.0)  # 12 s against 2 s
    assert h["variants"]["geometric"]["mean_final_error_m"] == pytest.approx(0.4)
    assert h["final_error_diff_m"] == pytest.approx(-0.2)  # paired differences -0.1 and -0.3
    assert h["final_error_diff_se_m"] == pytest.approx(0.1)  # std(-0.1, -0.3) = 0.1414 / sqrt(2)


def test_default_config_file_matches_builtin_defaults():
    from pathlib import Path

    from localize.schema import to_dict

    path = Path(__file__).resolve().parents[1] / "configs" / "auv" / "default.yaml"
    assert to_dict(load_config(AuvSimConfig, path)) == to_dict(AuvSimConfig())


def test_config_errors_are_clear(tmp_path):
    with pytest.raises(ConfigError, match=r"variants: got \['sonar'\], expected a non-empty list"):
        cfg_of("variants=[sonar]").validate()
    f = tmp_path / "c.yaml"
    f.write_text("scanner:\n  n_beams: 0\n")
    with pytest.raises(ConfigError) as e:
        load_config(AuvSimConfig, f)
    assert str(f) in str(e.value) and "n_beams" in str(e.value)
    # values that used to pass validation and then fail deep inside, or silently do something else
    for over, key in (("objects.max_range=.inf", "objects.max_range"), ("seed=-1", "seed"),
                      ("scanner.max_range=.inf", "scanner.max_range")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            cfg_of(over).validate()
    with pytest.raises(ConfigError, match=r"trajectory\.margin.*accept_radius"):
        plan_trajectory(replace(AuvSimConfig().trajectory, margin=24.9), 50.0, 50.0)
    with pytest.raises(ConfigError, match=r"trajectory\.kind: got 'loops'"):
        replace(AuvSimConfig().trajectory, kind="loops").validate()
    with pytest.raises(ConfigError, match=r"init: got 'Uniform'"):
        AuvSimConfig(init="Uniform").validate()


def test_trajectory_that_cannot_be_flown_is_an_error():
    """A path the controller cannot fly used to be accepted: the vehicle circled a waypoint until max_steps,
    or left the arena, and the Monte Carlo ran on that (review finding)."""
    base = AuvSimConfig().trajectory
    for kw, words in (({"lane_spacing": 2.0}, r"circles waypoint 2 .*2\.39 m in radius.*lane_spacing 2 m"),
                      ({"accept_radius": 0.3}, r"circles waypoint 1 .*accept_radius \(0\.3 m\).*1\.25 m"),
                      ({"max_yaw_rate_deg": 5.0}, r"circles waypoint .*14\.32 m in radius"),
                      ({"margin": 0.5}, r"leaves the 50 x 50 m arena \(x -2\.1\.\.52\.2.*margin \(0\.5 m\)")):
        with pytest.raises(ConfigError, match=words):
            plan_trajectory(replace(base, **kw), 50.0, 50.0)
    # a cap on the steps is not a fault, nor a single lane
    assert plan_trajectory(replace(base, max_steps=10), 50.0, 50.0).n_steps == 10
    one = plan_trajectory(replace(base, lane_spacing=1000.0), 50.0, 50.0)
    assert len(one.waypoints) == 2 and np.hypot(*(one.poses[-1, :2] - one.waypoints[-1])) < base.accept_radius


def test_planar_config_has_no_altitude_keys(tmp_path):
    """The core's altitude keys do nothing in the planar model: refused, and not written to config.yaml."""
    from localize.schema import to_dict

    for over in ("motion.alt_max=50", "motion.sigma_alt_walk=1", "filter.kld_bin_alt=5"):
        with pytest.raises(ConfigError, match=r"unknown key\(s\) \['(alt_max|sigma_alt_walk|kld_bin_alt)'\]"):
            cfg_of(over)
    with pytest.raises(ConfigError, match=r"motion: got 5, expected a mapping with keys") as e:  # nor offered
        cfg_of("motion=5")
    assert "alt" not in str(e.value) and "sigma_v" in str(e.value)
    d = to_dict(AuvSimConfig())
    assert not {k for k in d["motion"] if "alt" in k} and "kld_bin_alt" not in d["filter"]
    assert "sigma_v" in d["motion"] and "kld_bin_xy" in d["filter"]


def test_detector_belief_mismatch_is_named():
    from localize.auv.sim import model_mismatch

    assert model_mismatch(AuvSimConfig()) == []
    w = model_mismatch(cfg_of("detector.fov_deg=90", "objects.max_range=12"))
    assert len(w) == 2
    assert "objects.fov_deg is 120 but detector.fov_deg is 90" in w[0]
    assert "objects.max_range is 12 but detector.max_range is 15" in w[1]


def test_cli_summary_is_strict_json_and_a_failed_run_keeps_the_last_outputs(tmp_path, monkeypatch):
    """One run has no standard error of the paired difference: null, not a bare NaN that strict JSON
    readers refuse. A run that fails leaves the previous run's outputs whole: nothing is written before
    the runs end (review finding: config.yaml of the new run beside summary.json of the old)."""
    from localize.auv import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    out = tmp_path / "out"
    common = ["--runs", "1", "--particles", "50", "--out", str(out), "--no-progress", "--set", "trajectory.max_steps=8"]
    assert cli.main(p.parse_args(common + ["--seed", "0"])) == 0
    text = (out / "summary.json").read_text()
    s = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert s["final_error_diff_se_m"] is None and s["final_error_diff_m"] is not None
    before = {f.name: f.read_bytes() for f in out.iterdir()}

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr("localize.auv.sim.run_monte_carlo", boom)
    with pytest.raises(KeyboardInterrupt):
        cli.main(p.parse_args(common + ["--seed", "5"]))
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    monkeypatch.undo()

    # a failure while writing (the last plot): no new config.yaml or runs.csv beside the old summary.json
    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli, "plot_arena", full_disk)
    with pytest.raises(OSError, match="No space left"):
        cli.main(p.parse_args(common + ["--seed", "5"]))
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    # a folder that cannot be made is an error before the runs, and leaves nothing behind
    monkeypatch.setattr("localize.auv.sim.run_monte_carlo", boom)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(FormatError, match=r"afile/out: --out is inside .*afile, which is a file"):
        cli.main(p.parse_args(common[:4] + ["--out", str(tmp_path / "afile" / "out")] + common[6:]))
    with pytest.raises(FormatError, match=r"/proc/swapf_no_such/out: cannot create the output folder"):
        cli.main(p.parse_args(common[:4] + ["--out", "/proc/swapf_no_such/out"] + common[6:]))


def test_catalog_file_replaces_the_generated_arena(tmp_path):
    """The catalog.csv auv-sim writes can be fed back (--catalog): the same world, the same results; a
    catalog outside the arena or across the path is an error naming the file and the object."""
    from localize.auv import cli
    from localize.auv.world import write_catalog

    cfg = cfg_of("runs=1", "trajectory.max_steps=12")
    world = build_world(cfg)
    path = tmp_path / "catalog.csv"
    write_catalog(path, world.catalog)
    cfg2 = cfg_of("runs=1", "trajectory.max_steps=12", f"catalog={path}", "seed=0")
    w2 = build_world(cfg2)
    assert np.array_equal(w2.catalog.xy, world.catalog.xy) and np.array_equal(w2.catalog.cls, world.catalog.cls)
    a, b = run_monte_carlo(cfg, world=world), run_monte_carlo(cfg2)
    for v in ("semantic", "geometric"):
        assert np.array_equal(a.runs[v][0].error, b.runs[v][0].error)
    # an object outside the arena, and one on the path (the start: the first lane at y = 44)
    lines = path.read_text().splitlines()
    (tmp_path / "out.csv").write_text("\n".join(lines + ["tank,49.5,25.0,0.0,2.0,0.0"]) + "\n")
    with pytest.raises(ConfigError, match=rf"out\.csv: object {len(lines)} .*tank at \(49\.5, 25\) m\) reaches outside"):
        build_world(cfg_of("trajectory.max_steps=12", f"catalog={tmp_path / 'out.csv'}"))
    # a long pipe along the arena's edge lies inside it (its bounding circle would not: review finding)
    (tmp_path / "edge.csv").write_text("\n".join(lines + ["pipe,25.0,1.0,1.5707963,10.0,0.0"]) + "\n")
    assert len(build_world(cfg_of("trajectory.max_steps=12", f"catalog={tmp_path / 'edge.csv'}")).catalog.cls) == len(lines)
    (tmp_path / "on.csv").write_text("\n".join(lines + ["pipe,20.0,44.0,0.0,4.0,0.0"]) + "\n")
    with pytest.raises(ConfigError, match=rf"on\.csv: the planned path runs through object {len(lines)} .*pipe"):
        build_world(cfg_of("trajectory.max_steps=12", f"catalog={tmp_path / 'on.csv'}"))
    # a pillar between two poses of the path (1.25 m apart) is in its way; a pipe on the lane's line but
    # beyond its start (x 1 to 4, the lane begins at x = 6) is not (review findings)
    (tmp_path / "gap.csv").write_text("\n".join(lines + ["pillar,6.625,44.0,0.0,1.0,0.0"]) + "\n")
    with pytest.raises(ConfigError, match=rf"gap\.csv: the planned path runs through object {len(lines)} .*pillar"):
        build_world(cfg_of("trajectory.max_steps=12", f"catalog={tmp_path / 'gap.csv'}"))
    (tmp_path / "inline.csv").write_text("\n".join(lines + ["pipe,2.5,44.0,1.5707963267948966,3.0,0.0"]) + "\n")
    assert len(build_world(cfg_of("trajectory.max_steps=12", f"catalog={tmp_path / 'inline.csv'}")).catalog.cls) == len(lines)
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    assert cli.resolve_config(p.parse_args(["--catalog", str(path), "--out", str(tmp_path)])).catalog == str(path)
    for name in ("null", "[a].csv"):  # taken as a path, not as YAML
        assert cli.resolve_config(p.parse_args(["--catalog", name, "--out", str(tmp_path)])).catalog == name


def test_cli_writes_outputs(tmp_path):
    from localize.auv import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    out = tmp_path / "out"
    args = p.parse_args(["--runs", "1", "--particles", "200", "--seed", "3", "--out", str(out), "--no-progress",
                         "--set", "trajectory.max_steps=15"])
    assert cli.main(args) == 0
    for name in ("summary.json", "runs.csv", "error.png", "variance.png", "arena.png", "catalog.csv", "config.yaml"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    assert s["seed"] == 3 and s["n_particles"] == 200 and set(s["variants"]) == {"semantic", "geometric"}
    rows = (out / "runs.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("variant,run,final_error_m")
    import csv

    for row in csv.DictReader(rows):  # the claim, the estimator's part of it and the fit test, per run
        assert row["final_converged"] == str(int(row["final_compact"] == "1" and float(row["fit_z"]) >= -3.0))
        assert row["truth_in_ellipse"] in ("0", "1") and float(row["fit_time_s"]) > 0
    for v in ("semantic", "geometric"):
        d = s["variants"][v]
        assert {"final_compact_fraction", "false_convergence_fraction", "mean_fit_time_per_run_s"} <= set(d)
