"""``swapf run`` end to end on a tiny flight and a tiny untrained segmenter; stage skipping; bad inputs."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from localize.formats import FormatError, list_label_frames, read_label_png, read_poses, read_telemetry, write_telemetry
from localize.schema import ConfigError
from localize.taxonomy import SAT_CLASSES, UAV_CLASSES
from pipelines.cli import main as cli_main
from pipelines.config import load_pipeline_config
from pipelines.run import run_pipeline
from pipelines.testing import tiny_checkpoint
from scene import write_confusion


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A 10-frame 64 x 64 flight over a small synthetic city (video, telemetry, gt, camera, map)."""
    from pipelines.testing import city_flight

    d = city_flight(tmp_path_factory.mktemp("flight"), 400, 10, 64, altitude=100.0, speed=8.0)
    ck = tiny_checkpoint(d / "ck", UAV_CLASSES, "segformer")
    return d, ck


def _config(tmp_path, flight, **inputs):
    d, ck = flight
    cfg = {
        "name": "tiny", "out_dir": str(tmp_path / "out"),
        "inputs": {"video": str(d / "video.mp4"), "telemetry": str(d / "telemetry.csv"), "camera": str(d / "camera.yaml"),
                   "gt": str(d / "gt.csv"), "map": str(d / "map.png"), "gt_labels": str(d / "labels")},
        "segment": {"checkpoint": str(ck), "backend": "torch", "batch": 4},
        "localize": {"filter": {"n_particles": 300}, "observation": {"n_samples": 128},
                     "convergence": {"probe_positions": 8, "probe_yaws": 4}},
    }
    cfg["inputs"].update(inputs)
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


@pytest.mark.slow
def test_run_writes_outputs_and_skips_up_to_date_stages(tmp_path, flight, capsys):
    tel = tmp_path / "telemetry.csv"  # this test re-dates the telemetry: its own copy, not the shared fixture's
    shutil.copy2(flight[0] / "telemetry.csv", tel)
    p = _config(tmp_path, flight, telemetry=str(tel))
    assert cli_main(["run", "--config", str(p), "--no-progress"]) == 0
    out = tmp_path / "out"
    for name in ("poses.csv", "poses.tum", "diagnostics.csv", "metrics.json", "report.md", "trajectory.png", "error.png",
                 "labels/000009.png", "run.json", "labels_mosaic.png"):
        assert (out / name).exists(), name
    assert len(read_poses(out / "poses.csv")) == 10
    report = (out / "report.md").read_text()
    assert "Recall@10m" in report and "trajectory.png" in report and "| segment | ran |" in report
    assert "alt MAE (m)" in report and "| report | ran | - |" not in report  # the report stage's time is there too
    first = json.loads((out / "run.json").read_text())
    assert [s["status"] for s in first["stages"]] == ["not needed", "ran", "ran", "not needed", "ran"]
    t_poses = (out / "poses.csv").stat().st_mtime_ns
    r2 = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    assert [s["status"] for s in r2["stages"]][1:3] == ["skipped", "skipped"]
    assert (out / "poses.csv").stat().st_mtime_ns == t_poses
    # a changed localize section redoes only the localize stage
    r3 = run_pipeline(load_pipeline_config(str(p), ["seed=1"]), str(p), progress=False, log=lambda s: None)
    assert [s["status"] for s in r3["stages"]][1:3] == ["skipped", "ran"]
    # a newer input (telemetry touched) redoes localize; --force redoes everything
    later = time.time() + 2
    os.utime(tel, (later, later))
    r4 = run_pipeline(load_pipeline_config(str(p), ["seed=1"]), str(p), progress=False, log=lambda s: None)
    assert [s["status"] for s in r4["stages"]][1:3] == ["skipped", "ran"]
    r5 = run_pipeline(load_pipeline_config(str(p), ["seed=1"]), str(p), force=True, progress=False, log=lambda s: None)
    assert [s["status"] for s in r5["stages"]][1:3] == ["ran", "ran"]
    r5b = run_pipeline(load_pipeline_config(str(p), ["seed=1"]), str(p), progress=False, log=lambda s: None)
    assert [s["status"] for s in r5b["stages"]][1:3] == ["skipped", "skipped"]
    # an input replaced by other content with an older date (cp -p, rsync -a): localize is redone
    t0 = read_telemetry(tel)
    t0.vx[3] += 0.5
    past = time.time() - 1000
    write_telemetry(tel, t0)
    os.utime(tel, (past, past))
    r5c = run_pipeline(load_pipeline_config(str(p), ["seed=1"]), str(p), progress=False, log=lambda s: None)
    assert [s["status"] for s in r5c["stages"]][1:3] == ["skipped", "ran"]
    # a small input edited in place with the same size and date: seen by its content
    cam = tmp_path / "camera.yaml"
    shutil.copy2(flight[0] / "camera.yaml", cam)
    pc = ["seed=1", f"inputs.camera={cam}"]
    run_pipeline(load_pipeline_config(str(p), pc), str(p), progress=False, log=lambda s: None)
    st = cam.stat()
    text = cam.read_text()
    assert "hfov_deg: 60.0" in text
    cam.write_text(text.replace("hfov_deg: 60.0", "hfov_deg: 50.0"))
    os.utime(cam, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert cam.stat().st_size == st.st_size and cam.stat().st_mtime_ns == st.st_mtime_ns
    r5d = run_pipeline(load_pipeline_config(str(p), pc), str(p), progress=False, log=lambda s: None)
    assert r5d["stages"][2]["status"] == "ran"
    # another map file, older than the outputs: localize is redone all the same
    other = tmp_path / "other_map.png"
    shutil.copy2(flight[0] / "map.png", other)
    shutil.copy2(flight[0] / "map.yaml", tmp_path / "other_map.yaml")
    r6 = run_pipeline(load_pipeline_config(str(p), pc + [f"inputs.map={other}"]), str(p), progress=False,
                      log=lambda s: None)
    assert [s["status"] for s in r6["stages"]][1:3] == ["skipped", "ran"]


def test_reference_run_on_the_true_label_frames(tmp_path, flight):
    from localize.swapf.files import localize_from_files

    p = _config(tmp_path, flight)
    cfg = load_pipeline_config(str(p), ["reference_true_labels=true"])
    r = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    ref_dir = tmp_path / "out" / "reference_true_labels"
    assert [s["stage"] for s in r["stages"]] == ["map", "segment", "localize", "reference", "geojson", "report"]
    assert r["stages"][3]["status"] == "ran"
    ref = r["reference_true_labels"]
    # its own poses and metrics, from the true labels (not the untrained segmenter's): the trajectory that
    # the localizer gives on inputs.gt_labels directly, with the same config and seed
    d = flight[0]
    direct = localize_from_files(d / "map.png", d / "labels", d / "telemetry.csv", d / "camera.yaml", tmp_path / "direct",
                                 cfg.localize, gt_path=str(d / "gt.csv"), seed=cfg.seed, progress=False, plots=False)
    got, want = read_poses(ref_dir / "poses.csv"), read_poses(tmp_path / "direct" / "poses.csv")
    assert len(got) == 10 and (ref_dir / "metrics.json").is_file()
    assert np.array_equal(got.x, want.x) and np.array_equal(got.y, want.y) and np.array_equal(got.yaw, want.yaw)
    assert ref["frames"] == 10 and ref["recall10_all"] == direct["recall10_all"]
    assert not np.allclose(got.x, read_poses(tmp_path / "out" / "poses.csv").x)  # not the segmenter's run
    assert "## Reference: the same localizer on the true label frames" in (tmp_path / "out" / "report.md").read_text()
    r2 = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert r2["stages"][3]["status"] == "skipped" and r2["reference_true_labels"] == ref
    with pytest.raises(ConfigError, match="reference_true_labels.*inputs.gt_labels"):
        load_pipeline_config(str(_config(tmp_path, flight, gt_labels=None)), ["reference_true_labels=true"])


def test_map_from_a_satellite_image_is_segmented_and_scored(tmp_path, flight):
    from localize.formats import read_map
    from pipelines.report import map_agreement

    d, _ = flight
    unet = tiny_checkpoint(tmp_path / "ck", SAT_CLASSES, "unet")
    p = _config(tmp_path, flight, map=None, satellite=str(d / "map_rgb.png"), gt_map=str(d / "map.png"))
    cfg = load_pipeline_config(str(p), [f"map_segment.checkpoint={unet}", "map_segment.backend=torch",
                                        "map_segment.crop=128", "map_segment.stride=96"])
    r = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert r["stages"][0]["stage"] == "map" and r["stages"][0]["status"] == "ran"
    smap = read_map(tmp_path / "out" / "map" / "map.png")
    assert smap.classes == SAT_CLASSES and smap.labels.shape == read_map(d / "map.png").labels.shape
    # the report scores that map against the true one, the same numbers as map_agreement itself
    mq = r["map_quality"]
    assert mq == map_agreement(smap, read_map(d / "map.png"))  # (its numbers: the hand-counted test below)
    assert set(mq["iou"]) == set(SAT_CLASSES)
    assert "## The semantic map against the true map" in (tmp_path / "out" / "report.md").read_text()
    r2 = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert r2["stages"][0]["status"] == "skipped" and r2["map_quality"] == mq
    # the same out_dir on a ready map: the earlier run's segmented map goes (it would pass for this run's)
    ready = load_pipeline_config(str(p), [f"inputs.map={d / 'map.png'}", "inputs.satellite=null", "inputs.gt_map=null"])
    r3 = run_pipeline(ready, str(p), progress=False, log=lambda s: None)
    assert r3["stages"][0]["status"] == "not needed"
    assert not (tmp_path / "out" / "map").exists() and not (tmp_path / "out" / ".stages" / "map.json").exists()
    # only the map stage's own files go: a user's file beside them stays (the folder was removed whole), and a
    # ready map inside OUT/map is refused before anything is removed (it was deleted, then not found)
    r_seg = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert r_seg["stages"][0]["status"] == "ran"
    (tmp_path / "out" / "map" / "notes.txt").write_text("mine")
    run_pipeline(ready, str(p), progress=False, log=lambda s: None)
    assert sorted(x.name for x in (tmp_path / "out" / "map").iterdir()) == ["notes.txt"]
    inside = tmp_path / "out" / "map" / "kept.png"
    shutil.copy(d / "map.png", inside)
    shutil.copy(d / "map.yaml", inside.with_suffix(".yaml"))
    with pytest.raises(FormatError, match=r"inputs.map: .*kept.png is in .*map that this run writes"):
        run_pipeline(load_pipeline_config(str(p), [f"inputs.map={inside}", "inputs.satellite=null", "inputs.gt_map=null"]),
                     str(p), progress=False, log=lambda s: None)
    assert inside.is_file() and (tmp_path / "out" / "map" / "notes.txt").is_file()
    assert not any("trained only part of its schedule" in w for w in r["warnings"] + r2["warnings"])
    # a map segmenter whose training a time cap cut short is a warning in the report
    (unet / "metrics.json").write_text(json.dumps({"stopped_early": "after 34 of 192 planned steps (trainer.max_time 00:00:05:00)"}))
    r_cut = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    cut = [w for w in r_cut["warnings"] if "trained only part of its schedule" in w]
    assert len(cut) == 1 and str(unet) in cut[0] and "map segmenter" in cut[0] and "after 34 of 192" in cut[0]
    assert cut[0] in (tmp_path / "out" / "report.md").read_text()
    (unet / "metrics.json").unlink()
    # a true map on another grid is a warning, not a wrong score
    from localize.formats import SemanticMap, write_map

    small = read_map(d / "map.png")
    write_map(tmp_path / "small.png", SemanticMap(small.labels[:50, :60].copy(), small.meters_per_pixel, small.classes))
    r3 = run_pipeline(load_pipeline_config(str(p), [f"map_segment.checkpoint={unet}", "map_segment.backend=torch",
                                                    "map_segment.crop=128", "map_segment.stride=96",
                                                    f"inputs.gt_map={tmp_path / 'small.png'}"]),
                      str(p), progress=False, log=lambda s: None)
    assert r3["map_quality"] is None and any("not on the satellite image's pixel grid" in w for w in r3["warnings"])
    with pytest.raises(FormatError, match=r"cfg.yaml: inputs.gt_map: .*nope.png not found"):
        run_pipeline(load_pipeline_config(str(p), [f"map_segment.checkpoint={unet}", f"inputs.gt_map={tmp_path / 'nope.png'}"]),
                     str(p), progress=False, log=lambda s: None)
    with pytest.raises(ConfigError, match="inputs.gt_map"):
        load_pipeline_config(str(_config(tmp_path, flight, gt_map=str(d / "map.png"))))


def test_map_agreement_matches_classes_by_name_and_leaves_out_missing_ones():
    from localize.formats import SemanticMap
    from localize.taxonomy import IGNORE
    from pipelines.report import map_agreement

    true = SemanticMap(np.array([[0, 0, 1, 2], [1, 1, 2, IGNORE]], np.uint8), 1.0, ("road", "ground", "water"))
    pred = SemanticMap(np.array([[1, 0, 0, 0], [0, 0, 1, 1]], np.uint8), 1.0, ("ground", "road"))
    m = map_agreement(pred, true)
    # scored pixels: true road, road, ground, ground, ground (water and IGNORE left out); right: 4 of 5
    assert m["pixel_accuracy"] == pytest.approx(4 / 5)
    # ground: 3 right of 4 predicted (one true road) -> 3/4; road: 1 right, 2 true -> 1/2
    assert m["iou"] == {"ground": pytest.approx(3 / 4), "road": pytest.approx(1 / 2)}
    assert m["excluded"] == pytest.approx(2 / 7) and m["excluded_classes"] == ["water"]
    assert m["unlabeled"] == 0.0
    assert map_agreement(pred, SemanticMap(true.labels[:, :3].copy(), 1.0, true.classes)) is None
    # pixels the produced map leaves unknown (nodata) are not scored, and their share is said
    pred.labels[0, 0] = pred.labels[1, 1] = IGNORE  # a true road, a true ground
    m = map_agreement(pred, true)
    assert m["pixel_accuracy"] == pytest.approx(2 / 3) and m["unlabeled"] == pytest.approx(2 / 5)  # 2 of 3 left
    from pipelines.report import unlabeled_note

    assert unlabeled_note(m, "the map") == "; 40.0% of the scored pixels left unknown by the map and not counted"


def test_geojson_when_the_map_is_georeferenced(tmp_path, flight, monkeypatch):
    from localize.formats import read_map, write_map

    d, _ = flight
    smap = read_map(d / "map.png")
    smap.crs = "EPSG:32640"
    smap.geotransform = (300000.0, 1.0, 0.0, 2780000.0, 0.0, -1.0)
    write_map(tmp_path / "geo.png", smap)
    p = _config(tmp_path, flight, map=str(tmp_path / "geo.png"), gt_labels=None)
    r = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    gj = json.loads((tmp_path / "out" / "poses.geojson").read_text())
    assert r["georeferenced"] and gj["type"] == "FeatureCollection"
    lon, lat = gj["features"][1]["geometry"]["coordinates"]
    from pyproj import Transformer

    first = read_poses(tmp_path / "out" / "poses.csv")
    want = Transformer.from_crs("EPSG:32640", "EPSG:4326", always_xy=True).transform(300000.0 + first.x[0], 2780000.0 - first.y[0])
    assert (lon, lat) == pytest.approx(want, abs=1e-9)  # the first frame's estimate, in UTM 40N near Dubai
    # without pyproj (the geo extra) the run still finishes: no GeoJSON (an earlier run's removed), a warning
    import localize.geojson

    def no_pyproj(*a, **k):
        raise ModuleNotFoundError("No module named 'pyproj'", name="pyproj")

    monkeypatch.setattr(localize.geojson, "write_geojson", no_pyproj)
    r = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None, force=True)
    assert not (tmp_path / "out" / "poses.geojson").exists()
    assert any("is georeferenced but pyproj is not installed: no poses.geojson" in w for w in r["warnings"])
    assert [s["status"] for s in r["stages"] if s["stage"] == "geojson"] == ["not needed"]


def test_geojson_of_one_pose_has_no_single_point_linestring():
    from localize.formats import SemanticMap, Trajectory
    from localize.geojson import trajectory_geojson

    smap = SemanticMap(np.zeros((10, 10), np.uint8), 1.0, ("ground",), "EPSG:32640", (300000.0, 1.0, 0.0, 2780000.0, 0.0, -1.0))
    one = Trajectory(np.array([0]), np.array([5.0]), np.array([5.0]), np.array([100.0]), np.array([0.0]))
    gj = trajectory_geojson(smap, one, one)
    assert [f["geometry"]["type"] for f in gj["features"]] == ["Point"]  # RFC 7946: a LineString needs 2 positions
    two = Trajectory(np.arange(2), np.array([5.0, 6.0]), np.array([5.0, 5.0]), np.full(2, 100.0), np.zeros(2))
    feats = trajectory_geojson(smap, two, two)["features"]
    assert [f["geometry"]["type"] for f in feats] == ["LineString", "Point", "Point", "LineString"]
    # where they are: map metres (x right, y down from the top-left corner) -> UTM 40N (easting 300000 + x,
    # northing 2780000 - y) -> WGS84, by pyproj directly; [lon, lat] order (RFC 7946)
    from pyproj import Transformer

    tr = Transformer.from_crs("EPSG:32640", "EPSG:4326", always_xy=True)
    want = [list(tr.transform(300000.0 + x, 2780000.0 - y)) for x, y in ((5.0, 5.0), (6.0, 5.0))]
    for got, exp in zip([feats[1]["geometry"]["coordinates"], feats[2]["geometry"]["coordinates"]], want):
        assert got == pytest.approx(exp, abs=1e-9)
    np.testing.assert_allclose(feats[0]["geometry"]["coordinates"], want, rtol=0, atol=1e-9)  # the LineString too
    assert abs(want[1][0] - want[0][0]) * 111320 * np.cos(np.radians(want[0][1])) == pytest.approx(1.0, rel=0.01)  # 1 m east


def test_geojson_of_frames_without_a_pose_is_strict_json(tmp_path):
    """A NaN pose (or NaN std) is a null geometry / property, never a bare NaN, which JSON parsers reject."""
    from localize.formats import SemanticMap, Trajectory
    from localize.geojson import write_geojson

    smap = SemanticMap(np.zeros((10, 10), np.uint8), 1.0, ("ground",), "EPSG:32640", (300000.0, 1.0, 0.0, 2780000.0, 0.0, -1.0))
    est = Trajectory(np.arange(3), np.array([np.nan, 5.0, 6.0]), np.array([np.nan, 5.0, 5.0]), np.full(3, 100.0),
                     np.zeros(3), std_xy=np.array([np.nan, 1.0, 1.0]))
    write_geojson(tmp_path / "p.geojson", smap, est, est)
    text = (tmp_path / "p.geojson").read_text()
    gj = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    feats = gj["features"]
    assert [f["geometry"] and f["geometry"]["type"] for f in feats] == ["LineString", None, "Point", "Point", "LineString"]
    assert len(feats[0]["geometry"]["coordinates"]) == 2 and feats[1]["properties"]["std_xy_m"] is None


def test_telemetry_longer_and_shorter_than_the_video_are_warnings(tmp_path, flight):
    d, _ = flight
    tel = read_telemetry(d / "telemetry.csv")
    short = tmp_path / "short.csv"
    cut = lambda n: type(tel)(tel.frame[:n], tel.t[:n], tel.vx[:n], tel.vy[:n], tel.yaw_rate[:n],  # noqa: E731
                              None if tel.alt is None else tel.alt[:n])
    write_telemetry(short, cut(7))
    p = _config(tmp_path, flight, telemetry=str(short))
    said = []
    r = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=said.append)
    assert any("telemetry shorter than the video" in w for w in r["warnings"])
    assert len(read_poses(tmp_path / "out" / "poses.csv")) == 7
    assert "[run] localize: SWA-PF on 7 frame(s) (of 10 label frame(s))" in said, said  # what it localizes
    assert "telemetry shorter" in (tmp_path / "out" / "report.md").read_text()
    # longer: 3 extra rows beyond the video's last frame
    n = len(tel)
    longer = type(tel)(np.r_[tel.frame, n, n + 1, n + 2], np.r_[tel.t, tel.t[-1] + [1, 2, 3]], np.r_[tel.vx, [1, 1, 1]],
                       np.r_[tel.vy, [0, 0, 0]], np.r_[tel.yaw_rate, [0, 0, 0]],
                       None if tel.alt is None else np.r_[tel.alt, [100, 100, 100]])
    write_telemetry(tmp_path / "long.csv", longer)
    p = _config(tmp_path, flight, telemetry=str(tmp_path / "long.csv"))
    r = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    assert any("telemetry longer than the video" in w for w in r["warnings"])
    assert len(read_poses(tmp_path / "out" / "poses.csv")) == 10
    assert "telemetry longer than the video: 3 row(s) for frames 10..12" in (tmp_path / "out" / "report.md").read_text()


def test_a_damaged_video_is_reported_and_its_frames_are_predict_only_steps(tmp_path, flight):
    """Frames lost in a corrupt stretch: a warning in the report, every telemetry frame still localized,
    the lost ones as predict-only steps in diagnostics.csv."""
    import csv

    from pipelines.testing import damage_file, mp4_index_offset

    d, _ = flight
    video = tmp_path / "video.mp4"
    shutil.copy2(d / "video.mp4", video)
    idx = mp4_index_offset(video)
    assert idx > 0
    damage_file(video, 0.35, 0.65, keep_tail=video.stat().st_size - idx)  # the mp4 index kept: it opens
    p = _config(tmp_path, flight, video=str(video))
    r = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    out = tmp_path / "out"
    segmented = sorted(list_label_frames(out / "labels"))
    lost = sorted(set(range(10)) - set(segmented))
    assert lost and segmented and max(segmented) > max(lost)  # frames after the damage were processed
    report = (out / "report.md").read_text()
    assert "could not be decoded" in report and "predict-only steps" in report
    assert any(str(lost[0]) in w and "predict-only" in w for w in r["warnings"])
    assert len(read_poses(out / "poses.csv")) == 10
    with open(out / "diagnostics.csv", newline="") as fh:
        rows = {int(row["frame"]): row for row in csv.DictReader(fh)}
    assert sorted(rows) == list(range(10))
    assert [f for f, row in rows.items() if row["predict_only"] == "1"] == lost


def test_a_failed_run_leaves_the_previous_outputs_intact(tmp_path, flight):
    p = _config(tmp_path, flight)
    run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    out = tmp_path / "out"
    before = {q.relative_to(out): q.read_bytes() for q in out.rglob("*") if q.is_file() and not q.is_symlink()}
    broken = tmp_path / "broken.csv"
    broken.write_text("frame,t,vx,vy,yaw_rate\n0,0,1,0,0\n1,0.1,oops,0,0\n")
    p2 = _config(tmp_path, flight, telemetry=str(broken))
    with pytest.raises(FormatError, match=r"broken\.csv.*'vx'"):
        run_pipeline(load_pipeline_config(str(p2)), str(p2), progress=False, log=lambda s: None)
    after = {q.relative_to(out): q.read_bytes() for q in out.rglob("*") if q.is_file() and not q.is_symlink()}
    assert after == before  # nothing rewritten, nothing half-written, nothing left behind


def test_a_failed_segment_stage_leaves_no_report_of_the_labels_it_changed(tmp_path, flight, monkeypatch):
    """The segment stage works in place (it resumes): a failure after it started on the label frames left the
    earlier run's report.md and run.json, which said 'segment skipped', beside labels that were gone."""
    import pipelines.segment_video as sv

    p = _config(tmp_path, flight)
    run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    out = tmp_path / "out"
    assert (out / "report.md").is_file() and (out / "run.json").is_file()

    def broken(*a, **k):
        raise ValueError("weights do not match their checksum")

    monkeypatch.setattr(sv, "segment_video", broken)
    with pytest.raises(ValueError, match="checksum"):
        run_pipeline(load_pipeline_config(str(p), ["segment.stride=2"]), str(p), progress=False, log=lambda s: None)
    assert not (out / "report.md").exists() and not (out / "run.json").exists()


def test_bad_inputs_are_clear_errors(tmp_path, flight, capsys):
    d, ck = flight
    (tmp_path / "bad.mp4").write_bytes(b"\x00" * 100)
    p = _config(tmp_path, flight, video=str(tmp_path / "bad.mp4"))
    with pytest.raises(FormatError, match="bad.mp4.*cannot open"):
        run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    assert not (tmp_path / "out" / "labels").exists()  # nothing started
    # a missing input names the config key; a relative path says where it is read from
    p = _config(tmp_path, flight, telemetry="flight/telemetry.csv")
    with pytest.raises(FormatError, match=r"cfg.yaml: inputs.telemetry: flight/telemetry.csv not found \(a relative path "
                                          r"is read from the current folder"):
        run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    # a map without its sidecar
    shutil.copy(d / "map.png", tmp_path / "nosidecar.png")
    p = _config(tmp_path, flight, map=str(tmp_path / "nosidecar.png"))
    with pytest.raises(FormatError, match=r"missing sidecar \S*/nosidecar.yaml"):
        run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    # checkpoint classes not matching the config
    sat = tiny_checkpoint(tmp_path / "ck", SAT_CLASSES, "segformer")
    p = _config(tmp_path, flight)
    cfg = load_pipeline_config(str(p), [f"segment.checkpoint={sat}"])
    with pytest.raises(ValueError, match="classes.json.*do not match"):
        run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    # a bad true label frame and a mapping to a class the map lacks: errors before anything is written
    import numpy as np

    from localize.formats import write_png

    bad_labels = tmp_path / "badlabels"
    shutil.copytree(d / "labels", bad_labels)
    write_png(bad_labels / "000007.png", np.full((64, 64), 9, np.uint8))
    p = _config(tmp_path, flight, gt_labels=str(bad_labels))
    with pytest.raises(FormatError, match=r"000007\.png: label image holds class id\(s\) \[9\], expected 0\.\.6"):
        run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    cfg = load_pipeline_config(str(_config(tmp_path, flight)), ["localize.mapping.roof=lava"])
    with pytest.raises(ValueError, match=r"localize.mapping in .*cfg.yaml.*lava"):
        run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert not (tmp_path / "out").exists()
    # a start prior the map cannot hold: refused before the video is segmented, naming the config key
    for over, says in (("localize.init.start_xy_m=[9000,10]", r"cfg.yaml: localize.init.start_xy_m: \[9000.0, 10.0\] is off the map"),
                       ("localize.init.start_lonlat=[55.27,25.2]", r"cfg.yaml: localize.init.start_lonlat: .* not georeferenced")):
        cfg = load_pipeline_config(str(_config(tmp_path, flight)), [over])
        with pytest.raises(ValueError, match=says):
            run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
        assert not (tmp_path / "out").exists()
    # a confusion file that is not one (an image): refused before anything runs, naming it
    cfg = load_pipeline_config(str(_config(tmp_path, flight)), [f"localize.observation.confusion={d / 'map.png'}"])
    with pytest.raises(ConfigError, match=r"observation.confusion: .*map\.png is not a UTF-8 CSV"):
        run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match=r"seed: got -1, expected an integer in \[0, 2\^32\)"):
        load_pipeline_config(str(p), ["seed=-1"])
    with pytest.raises(ConfigError, match=r"satellite_mpp: -1.0, expected a positive number"):  # before the model loads
        load_pipeline_config(str(p), ["inputs.satellite_mpp=-1.0"])
    for key in ("segment.threads", "map_segment.threads"):  # the second's check was unreachable code
        with pytest.raises(ConfigError, match=r"threads: 0, expected a positive integer or null"):
            load_pipeline_config(str(p), [f"{key}=0"])
    # config errors name the key
    with pytest.raises(ConfigError, match=r"unknown key.*bogus|bogus.*unknown key"):
        load_pipeline_config(str(p), ["segment.bogus=1"])
    with pytest.raises(ConfigError, match="exactly one of 'map'"):
        load_pipeline_config(str(p), [f"inputs.satellite={d / 'map.png'}"])
    with pytest.raises(ConfigError, match="localize.uav_classes"):
        load_pipeline_config(str(p), ["segment.classes=[a, b]"])
    # through the CLI: exit code 2 and the file in the message
    p = _config(tmp_path, flight, video=str(tmp_path / "bad.mp4"))
    capsys.readouterr()
    assert cli_main(["run", "--config", str(p), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "swapf run: error:" in err and "bad.mp4" in err and "cannot open" in err


def test_shipped_pipeline_configs_validate():
    """Every file in configs/pipeline/ is a pipeline config (`swapf run --config` takes any of them); the
    seg configs it trains sit in configs/seg/ and write checkpoints/<their file name>."""
    from pathlib import Path

    from seg.config import load_seg_config

    root = Path(__file__).resolve().parents[1] / "configs"
    files = sorted((root / "pipeline").glob("*.yaml"))
    assert files
    for f in files:
        cfg = load_pipeline_config(str(f))
        assert cfg.localize.mapping["water"] in (None, "water", "auto")
    for name in ("segformer_b0_dubai-uav7-256_demo", "unet_vgg16_dubai-sat4_demo"):
        seg = load_seg_config(str(root / "seg" / f"{name}.yaml"))
        assert seg.run == name and seg.model.num_labels in (None, len(seg.classes))


@pytest.mark.slow
def test_segment_stage_redoes_stale_labels_and_remakes_deleted_ones(tmp_path, flight):
    """New weights (even copied with an older date) re-segment every frame instead of resuming into the
    old labels; a deleted label frame is made again (and only it); batch size alone changes nothing."""
    d, ck = flight
    mine = tmp_path / "ck"
    shutil.copytree(ck, mine)
    p = _config(tmp_path, flight)
    cfg = load_pipeline_config(str(p), [f"segment.checkpoint={mine}"])
    run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    labels = tmp_path / "out" / "labels"
    before = {k: read_label_png(f) for k, f in list_label_frames(labels).items()}
    other = tiny_checkpoint(tmp_path / "other", UAV_CLASSES, "segformer", seed=3)
    shutil.copy2(other / "model.safetensors", mine / "model.safetensors")  # keeps the other file's (older) date
    past = time.time() - 1000
    os.utime(mine / "model.safetensors", (past, past))
    r = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert r["stages"][1]["status"] == "ran" and r["stages"][1]["note"].startswith("10 segmented, 0 resumed")
    after = {k: read_label_png(f) for k, f in list_label_frames(labels).items()}
    assert any(not np.array_equal(before[k], after[k]) for k in before)
    (tmp_path / "fresh").mkdir()
    fresh = _config(tmp_path / "fresh", flight)
    run_pipeline(load_pipeline_config(str(fresh), [f"segment.checkpoint={mine}"]), str(fresh), progress=False,
                 log=lambda s: None)
    ref = {k: read_label_png(f) for k, f in list_label_frames(tmp_path / "fresh" / "out" / "labels").items()}
    assert all(np.array_equal(ref[k], after[k]) for k in ref)
    (labels / "000004.png").unlink()
    r = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert r["stages"][1]["note"].startswith("1 segmented, 9 resumed") and (labels / "000004.png").is_file()
    r = run_pipeline(load_pipeline_config(str(p), [f"segment.checkpoint={mine}", "segment.batch=2"]), str(p),
                     progress=False, log=lambda s: None)
    assert [s["status"] for s in r["stages"]][1:3] == ["skipped", "skipped"]


def test_report_lists_only_this_configs_outputs_and_keeps_the_pipeline_config(tmp_path, flight):
    p = _config(tmp_path, flight)
    run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    out = tmp_path / "out"
    assert (out / "error.png").is_file() and (out / "metrics.json").is_file()
    # OUT/config.yaml is the pipeline's resolved config; the localizer's is beside it
    assert "inputs" in yaml.safe_load((out / "config.yaml").read_text())
    assert "filter" in yaml.safe_load((out / "localize_config.yaml").read_text())
    run_pipeline(load_pipeline_config(str(p), ["plots=false", "inputs.gt=null"]), str(p), progress=False,
                 log=lambda s: None)
    report = (out / "report.md").read_text()
    # the earlier run's plots and metrics are gone from OUT (they would read as this run's), and not listed
    assert not any((out / n).exists() for n in ("error.png", "trajectory.png", "metrics.json"))
    assert "error.png" not in report and "trajectory.png" not in report and "metrics.json" not in report
    assert "inputs" in yaml.safe_load((out / "config.yaml").read_text())


def test_stride_keeps_the_frames_after_the_last_segmented_one(tmp_path):
    """10 video frames at stride 4: labels 0, 4, 8; frame 9 is a predict-only step, not 'telemetry too long'."""
    from localize.formats import Telemetry, list_label_frames, read_label_png, read_telemetry, write_label_frame, write_telemetry
    from pipelines.run import align_frames

    n = 10
    tel = Telemetry(np.arange(n), np.arange(n, dtype=float), np.ones(n), np.zeros(n), np.zeros(n))
    write_telemetry(tmp_path / "tel.csv", tel)
    lab = tmp_path / "labels"
    for k in (0, 4, 8):
        write_label_frame(lab, k, np.zeros((6, 8), np.uint8))
    labs, tel_path, warnings = align_frames(tel, list_label_frames(lab), 4, (6, 8), tmp_path / "out", tmp_path / "tel.csv",
                                            lab, video_last=9)
    assert not any("longer than the video" in w for w in warnings)
    assert read_telemetry(tel_path).frame.tolist() == list(range(10))
    frames = list_label_frames(labs)
    assert sorted(frames) == list(range(10))
    assert (read_label_png(frames[9]) == 255).all() and (read_label_png(frames[8]) == 0).all()
    # without the video's length (an older labels folder) the rows after the last label frame are dropped, with a warning
    _, tel_path, warnings = align_frames(tel, list_label_frames(lab), 4, (6, 8), tmp_path / "out2", tmp_path / "tel.csv", lab)
    assert read_telemetry(tel_path).frame.tolist() == list(range(9))
    assert any("telemetry longer than the video: 1 row(s) for frames 9..9" in w for w in warnings)


def test_swapf_localize_reads_strided_segment_video_output(tmp_path, flight, capsys):
    """segment-video --stride 2 then swapf localize: the frames it skipped are predict-only steps (its
    segment.json says so); the same PNGs without that record are an incomplete folder: a clear error."""
    import csv

    from pipelines.segment_video import segment_video

    d, ck = flight
    labels = tmp_path / "labels"
    segment_video(ck, d / "video.mp4", labels, stride=2, progress=False)
    assert sorted(list_label_frames(labels)) == [0, 2, 4, 6, 8]
    args = ["localize", "--map", str(d / "map.png"), "--labels", str(labels), "--telemetry", str(d / "telemetry.csv"),
            "--camera", str(d / "camera.yaml"), "--set", "filter.n_particles=300", "--set", "observation.n_samples=128",
            "--no-plots", "--quiet"]
    assert cli_main(args + ["--out", str(tmp_path / "loc")]) == 0
    assert len(read_poses(tmp_path / "loc" / "poses.csv")) == 10
    with open(tmp_path / "loc" / "diagnostics.csv", newline="") as fh:
        only_predict = [int(r["frame"]) for r in csv.DictReader(fh) if r["predict_only"] == "1"]
    assert only_predict == [1, 3, 5, 7, 9]
    bare = tmp_path / "bare"
    shutil.copytree(labels, bare, ignore=shutil.ignore_patterns("segment.json"))
    capsys.readouterr()
    assert cli_main(args[:4] + [str(bare)] + args[5:] + ["--out", str(tmp_path / "loc2")]) == 2
    assert re.search(r"bare: label frame\(s\) missing for telemetry frame\(s\) \[1, 3, 5, 7, 9\]", capsys.readouterr().err)
    # labels made by a checkpoint of other classes (a satellite U-Net's) are refused, not misread
    meta = json.loads((labels / "segment.json").read_text())
    meta["classes"] = ["building", "ground", "road", "vegetation"]
    (labels / "segment.json").write_text(json.dumps(meta))
    assert cli_main(args + ["--out", str(tmp_path / "loc3")]) == 2
    err = capsys.readouterr().err
    assert "segment.json: the label frames were made by a checkpoint with classes ['building'" in err
    # a compass asked for without a yaw column: the telemetry file is named
    assert cli_main(args[:4] + [str(bare)] + args[5:] + ["--set", "use_compass=true", "--out", str(tmp_path / "loc4")]) == 2
    assert "telemetry.csv: config use_compass: true, but the telemetry has no yaw column" in capsys.readouterr().err


def test_swapf_localize_stops_where_a_truncated_videos_decoding_stopped(tmp_path, flight, capsys):
    """segment-video of a truncated video records where decoding stopped (segment.json: missing_after); swapf
    localize then leaves the telemetry rows after it out with a warning, as swapf run does (it had refused
    the whole flight for the missing label frames)."""
    from pipelines.segment_video import segment_video

    d, ck = flight
    labels = tmp_path / "labels"
    segment_video(ck, d / "video.mp4", labels, progress=False)
    for f in range(6, 10):  # the video as if cut after frame 5
        (labels / f"{f:06d}.png").unlink()
    meta = json.loads((labels / "segment.json").read_text())
    meta.update(frames=list(range(6)), written=6, last_frame=5, missing_after=6)
    (labels / "segment.json").write_text(json.dumps(meta))
    args = ["localize", "--map", str(d / "map.png"), "--labels", str(labels), "--telemetry", str(d / "telemetry.csv"),
            "--camera", str(d / "camera.yaml"), "--gt", str(d / "gt.csv"), "--set", "filter.n_particles=300",
            "--set", "observation.n_samples=128", "--no-plots", "--quiet"]
    capsys.readouterr()
    assert cli_main(args + ["--out", str(tmp_path / "loc")]) == 0
    assert "telemetry.csv: 4 row(s) for frames 6..9 come after frame 5, where the video's decoding stopped" in \
        capsys.readouterr().err
    assert read_poses(tmp_path / "loc" / "poses.csv").frame.tolist() == list(range(6))
    assert json.loads((tmp_path / "loc" / "metrics.json").read_text())["frames"] == 6
    # without the record of where decoding stopped, missing frames are still an error
    meta.pop("missing_after")
    (labels / "segment.json").write_text(json.dumps(meta))
    assert cli_main(args + ["--out", str(tmp_path / "loc2")]) == 2
    assert re.search(r"label frame\(s\) missing for telemetry frame\(s\) \[6, 7, 8, 9\]", capsys.readouterr().err)


@pytest.mark.slow
def test_checkpoint_config_edit_redoes_segment_and_overlay_is_an_output(tmp_path, flight):
    """The input scale lives in the checkpoint's config.yaml: editing it re-segments (not "skipped"); an
    overlay asked for later is made without discarding the labels, and a deleted one is made again."""
    d, ck = flight
    mine = tmp_path / "ck"
    shutil.copytree(ck, mine)
    p = _config(tmp_path, flight)
    over = [f"segment.checkpoint={mine}"]
    run_pipeline(load_pipeline_config(str(p), over), str(p), progress=False, log=lambda s: None)
    cfg = yaml.safe_load((mine / "config.yaml").read_text())
    cfg["model"]["input_scale"] = 0.5
    (mine / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    r = run_pipeline(load_pipeline_config(str(p), over), str(p), progress=False, log=lambda s: None)
    assert r["stages"][1]["status"] == "ran" and r["stages"][1]["note"].startswith("10 segmented, 0 resumed")
    r = run_pipeline(load_pipeline_config(str(p), over + ["segment.overlay=true"]), str(p), progress=False,
                     log=lambda s: None)
    overlay = tmp_path / "out" / "overlay.mp4"
    assert r["stages"][1]["status"] == "ran" and "10 resumed" in r["stages"][1]["note"] and overlay.is_file()
    r = run_pipeline(load_pipeline_config(str(p), over + ["segment.overlay=true"]), str(p), progress=False,
                     log=lambda s: None)
    assert r["stages"][1]["status"] == "skipped"
    overlay.unlink()
    r = run_pipeline(load_pipeline_config(str(p), over + ["segment.overlay=true"]), str(p), progress=False,
                     log=lambda s: None)
    assert r["stages"][1]["status"] == "ran" and overlay.is_file()
    # the overlay no longer asked for: an old one does not stay beside this run's outputs
    r = run_pipeline(load_pipeline_config(str(p), over), str(p), progress=False, log=lambda s: None)
    assert not overlay.exists() and r["stages"][1]["status"] in ("skipped", "ran")
    assert r["stages"][1]["status"] == "skipped" or "10 resumed" in r["stages"][1]["note"]  # the labels kept


def test_cli_names_the_extra_to_install_when_a_dependency_is_missing(monkeypatch, capsys):
    """`swapf train` in a core-only install: a one-line hint naming the extra, not a traceback."""
    import importlib

    import pipelines.cli as cli

    real = importlib.import_module

    def fake(name, *a, **k):
        if name == "seg.cli_train":
            raise ModuleNotFoundError("No module named 'lightning'", name="lightning")
        if name == "localize.cli":
            raise ModuleNotFoundError("No module named 'yaml'", name="yaml")  # a core dependency
        return real(name, *a, **k)

    monkeypatch.setattr(cli.importlib, "import_module", fake)
    assert cli.main(["train", "--config", "x.yaml"]) == 2
    err = capsys.readouterr().err
    assert "swapf train: needs the 'seg' extra (lightning is not installed)" in err and "pip install" in err
    with pytest.raises(ModuleNotFoundError):  # not an extra's module: a broken install, shown as is
        cli.main(["localize", "--help"])


def test_the_localizer_weighs_classes_by_the_segmenter_validation_confusion(tmp_path, flight):
    """segment.class_reliability (default on): the checkpoint's confusion.csv sets the localizer's
    class reliability, recorded in the summary, the resolved config and the report; the true-label
    reference keeps every class reliable; off (or no confusion.csv), nothing is weighed."""
    d, ck = flight
    ck2 = tmp_path / "ck"
    shutil.copytree(ck, ck2)
    write_confusion(ck2 / "confusion.csv", 0.6)
    p = _config(tmp_path, flight)
    cfg = load_pipeline_config(str(p), [f"segment.checkpoint={ck2}", "reference_true_labels=true"])
    r = run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    rel = r["localize"]["class_reliability"]
    assert rel and all(0 < v < 1 for v in rel.values())
    coef = r["localize"]["class_coefficients"]
    assert set(rel) <= set(coef) and all(0 < coef[c] < 1 for c in rel)
    assert "class_reliability" not in r["reference_true_labels"]
    out = tmp_path / "out"
    assert str(ck2 / "confusion.csv") in (out / "localize_config.yaml").read_text()
    assert "Class reliability" in (out / "report.md").read_text()
    off = run_pipeline(load_pipeline_config(str(p), [f"segment.checkpoint={ck2}", "segment.class_reliability=false"]),
                       str(p), progress=False, log=lambda s: None)
    assert off["stages"][2]["status"] == "ran" and "class_reliability" not in off["localize"]
    assert off["stages"][1]["status"] == "skipped"  # the labels do not depend on it
    assert not any("class_reliability" in w for w in off["warnings"])
    (ck2 / "confusion.csv").unlink()  # a checkpoint without one: a warning, every class reliable
    none = run_pipeline(load_pipeline_config(str(p), [f"segment.checkpoint={ck2}"]), str(p), progress=False,
                        log=lambda s: None)
    assert "class_reliability" not in none["localize"]
    assert any("segment.class_reliability" in w and "confusion.csv not found" in w for w in none["warnings"])


def test_a_bad_confusion_file_is_named_as_the_config_sets_it(tmp_path, flight, monkeypatch):
    """Errors about the confusion matrix name what the user set (review finding): the checkpoint's
    (segment.class_reliability), not a localize key they never wrote; a file name given in the config is
    not taken for a key."""
    d, ck = flight
    ck2 = tmp_path / "ck"
    shutil.copytree(ck, ck2)
    (ck2 / "confusion.csv").write_bytes(b"\xff\xfe\x00binary")
    p = _config(tmp_path, flight)
    cfg = load_pipeline_config(str(p), [f"segment.checkpoint={ck2}"])
    with pytest.raises(ConfigError, match=r"cfg.yaml: segment.class_reliability: the UAV checkpoint's confusion "
                                          r"matrix: .*ck/confusion.csv is not a UTF-8 CSV.*set "
                                          r"segment.class_reliability: false"):
        run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert not (tmp_path / "out").exists()
    # the user's own file, by a bare relative name, with classes of another taxonomy
    monkeypatch.chdir(tmp_path)
    write_confusion(tmp_path / "confusion.csv", 0.6, classes=("lava", "ice"))
    cfg = load_pipeline_config(str(p), ["localize.observation.confusion=confusion.csv"])
    with pytest.raises(ConfigError) as e:
        run_pipeline(cfg, str(p), progress=False, log=lambda s: None)
    assert "localize.confusion.csv" not in str(e.value) and "confusion.csv" in str(e.value)
    assert str(e.value).startswith(f"{p} (the localize section): ")


def test_an_interrupted_stage_is_not_skipped_under_its_earlier_stamp(tmp_path, flight, monkeypatch):
    """A localize stage interrupted after writing poses.csv (another seed) must run again, not be taken as
    up to date under the stamp of the run before; a confusion file named in the config is an input."""
    import localize.swapf.files as files

    p = _config(tmp_path, flight)
    first = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    assert first["stages"][2]["status"] == "ran"
    out = tmp_path / "out"
    poses0 = (out / "poses.csv").read_bytes()
    real = files.localize_from_files

    def interrupted(*a, **k):
        real(*a, **k)  # the outputs are written, then the run dies before its stamp
        raise KeyboardInterrupt

    monkeypatch.setattr(files, "localize_from_files", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(load_pipeline_config(str(p), ["seed=7"]), str(p), progress=False, log=lambda s: None)
    monkeypatch.setattr(files, "localize_from_files", real)
    again = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    assert again["stages"][2]["status"] == "ran"
    assert (out / "poses.csv").read_bytes() == poses0  # seed 0's poses again, not seed 7's
    conf = tmp_path / "conf.csv"
    write_confusion(conf, 0.6)
    over = [f"localize.observation.confusion={conf}"]
    assert run_pipeline(load_pipeline_config(str(p), over), str(p), progress=False, log=lambda s: None)["stages"][2]["status"] == "ran"
    assert run_pipeline(load_pipeline_config(str(p), over), str(p), progress=False, log=lambda s: None)["stages"][2]["status"] == "skipped"
    write_confusion(conf, 0.8)  # the same path, another reliability: the stage is redone
    assert run_pipeline(load_pipeline_config(str(p), over), str(p), progress=False, log=lambda s: None)["stages"][2]["status"] == "ran"


def test_an_input_inside_the_runs_outputs_is_refused(tmp_path, flight):
    """out_dir = the flight's folder: its true label frames would be replaced by the segmenter's."""
    d = tmp_path / "flight"  # a copy: were the refusal broken, the module's shared flight would be overwritten
    shutil.copytree(flight[0], d)
    flight = (d, flight[1])
    p = _config(tmp_path, flight)
    before = sorted(q.name for q in d.iterdir())
    with pytest.raises(FormatError, match=r"inputs.gt_labels: .*labels is in .*labels that this run writes"):
        run_pipeline(load_pipeline_config(str(p), [f"out_dir={d}"]), str(p), progress=False, log=lambda s: None)
    assert sorted(q.name for q in d.iterdir()) == before  # refused before anything was written
    # without inputs.gt_labels no input lies in labels/, but the segment stage would still delete them
    frames = sorted(q.name for q in (d / "labels").iterdir())
    with pytest.raises(FormatError, match=r"labels holds 10 label frame\(s\) but no segment.json"):
        run_pipeline(load_pipeline_config(str(p), [f"out_dir={d}", "inputs.gt_labels=null"]), str(p), progress=False,
                     log=lambda s: None)
    assert sorted(q.name for q in d.iterdir()) == before and sorted(q.name for q in (d / "labels").iterdir()) == frames


def test_changes_that_leave_the_labels_alone_do_not_redo_segmentation_or_localization(tmp_path, flight):
    """Asking for previews later draws them from the label frames (the segment stage resumes, nothing is
    segmented) and the localize stage, whose labels did not change, is skipped; the camera's field of view
    does not change the labels (the localizer reads it, so localize runs again)."""
    d, _ = flight
    cam = tmp_path / "camera.yaml"
    shutil.copy2(d / "camera.yaml", cam)
    p = _config(tmp_path, flight, camera=str(cam))
    run = lambda *o: run_pipeline(load_pipeline_config(str(p), list(o)), str(p), progress=False, log=lambda s: None)  # noqa: E731
    run()
    r = run("segment.previews=true")
    assert [s["status"] for s in r["stages"]][1:3] == ["ran", "skipped"] and r["stages"][1]["note"].startswith("0 segmented, 10 resumed")
    assert len(list((tmp_path / "out" / "labels" / "preview").glob("[0-9]*.png"))) == 10
    assert [s["status"] for s in run("segment.previews=true")["stages"]][1:3] == ["skipped", "skipped"]
    cam.write_text(cam.read_text().replace("60.0", "62.0"))
    assert [s["status"] for s in run("segment.previews=true")["stages"]][1:3] == ["skipped", "ran"]


def test_a_camera_in_radians_and_frames_of_another_size_than_training_are_warnings(tmp_path, flight):
    d, ck = flight
    cam = tmp_path / "camera.yaml"
    cam.write_text((d / "camera.yaml").read_text().replace("60.0", "1.0472"))
    p = _config(tmp_path, flight, camera=str(cam))
    r = run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)
    assert any("hfov_deg 1.0472" in w and "write 60 (degrees)" in w for w in r["warnings"]), r["warnings"]
    from seg.config import load_seg_config

    crop = load_seg_config(str(ck / "config.yaml")).data.crop_size
    size_warned = any(f"was trained on {crop} x {crop} px frames and segments 64 x 64" in w for w in r["warnings"])
    assert size_warned == (crop != 64)
    ck2 = tmp_path / "ck128"  # the same weights, said to be trained on 128 px frames
    shutil.copytree(ck, ck2)
    (ck2 / "config.yaml").write_text((ck2 / "config.yaml").read_text().replace(f"crop_size: {crop}", "crop_size: 128"))
    r2 = run_pipeline(load_pipeline_config(str(p), [f"segment.checkpoint={ck2}"]), str(p), progress=False, log=lambda s: None)
    assert any("was trained on 128 x 128 px frames and segments 64 x 64" in w for w in r2["warnings"]), r2["warnings"]
    assert "truth in 95 % ellipse" in (tmp_path / "out" / "report.md").read_text()


def test_source_hash_follows_the_code_by_content(tmp_path, monkeypatch):
    """A stage's stamp holds a hash of the code that computes it: an edit to any module of a package
    changes it, the same content (touched, or another checkout) does not."""
    from pipelines.stages import source_hash

    pkg = tmp_path / "swapf_probe_pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    mod = pkg / "sub" / "step.py"
    mod.write_text("def f(x):\n    return x + 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    source_hash.cache_clear()
    a = source_hash("swapf_probe_pkg")
    source_hash.cache_clear()
    os.utime(mod, (time.time() + 5, time.time() + 5))
    assert source_hash("swapf_probe_pkg") == a  # touched, same content
    source_hash.cache_clear()
    mod.write_text("def f(x):\n    return x + 2\n")
    assert source_hash("swapf_probe_pkg") != a  # a submodule edited
    assert source_hash("localize.formats") != source_hash("localize")  # a module alone, a package
    # a namespace package: every portion counts
    for portion in ("a", "b"):
        (tmp_path / portion / "swapf_probe_ns").mkdir(parents=True)
        (tmp_path / portion / "swapf_probe_ns" / f"mod_{portion}.py").write_text("X = 1\n")
        monkeypatch.syspath_prepend(str(tmp_path / portion))
    seen = set()
    for portion in ("a", "b"):  # an edit in either portion changes it
        source_hash.cache_clear()
        seen.add(source_hash("swapf_probe_ns"))
        (tmp_path / portion / "swapf_probe_ns" / f"mod_{portion}.py").write_text("X = 2\n")
    source_hash.cache_clear()
    seen.add(source_hash("swapf_probe_ns"))
    assert len(seen) == 3
    assert len(source_hash("sys")) == 16  # built in, no source: the installed version stands for it
    with pytest.raises(ModuleNotFoundError, match="no_such_module"):
        source_hash("no_such_module")
    source_hash.cache_clear()


def test_other_code_redoes_the_stages_it_computes(tmp_path, flight, monkeypatch):
    """Stamps written by other code are stale: another localizer redoes localize only, another
    segmenter redoes segmentation (from scratch, not resumed) and localize (its labels were written again)."""
    import pipelines.run as run_mod

    p = _config(tmp_path, flight)
    run = lambda: run_pipeline(load_pipeline_config(str(p)), str(p), progress=False, log=lambda s: None)  # noqa: E731
    run()
    assert [s["status"] for s in run()["stages"]][1:3] == ["skipped", "skipped"]
    monkeypatch.setattr(run_mod, "LOCALIZE_CODE", ("localize.swapf",))  # stands for an edited localize/
    assert [s["status"] for s in run()["stages"]][1:3] == ["skipped", "ran"]
    assert [s["status"] for s in run()["stages"]][1:3] == ["skipped", "skipped"]
    monkeypatch.setattr(run_mod, "SEGMENT_CODE", ("seg",))  # stands for an edited segmenter
    r = run()
    assert [s["status"] for s in r["stages"]][1:3] == ["ran", "ran"]
    assert r["stages"][1]["note"].startswith("10 segmented, 0 resumed")


def test_the_map_window_stride_follows_the_crop_unless_given():
    from localize.schema import from_dict
    from pipelines.config import MapSegmentConfig

    assert from_dict(MapSegmentConfig, {}).window_stride == 384  # 3/4 of the default 512
    small = from_dict(MapSegmentConfig, {"crop": 128})
    small.validate()  # a smaller crop alone is enough (a fixed 384 failed: stride > crop)
    assert small.window_stride == 96
    assert from_dict(MapSegmentConfig, {"crop": 128, "stride": 64}).window_stride == 64
    with pytest.raises(ConfigError, match=r"stride: 200, expected 1 <= stride <= crop \(128\), or null"):
        from_dict(MapSegmentConfig, {"crop": 128, "stride": 200}).validate()


def test_label_mosaic_of_an_earlier_run_is_removed_when_none_can_be_made(tmp_path, flight):
    """The report links labels_mosaic.png when it exists: a stale one must not stand for this run's labels."""
    from pipelines.report import label_mosaic

    d, _ = flight
    out = tmp_path / "labels_mosaic.png"
    assert label_mosaic(out, d / "video.mp4", d / "labels", UAV_CLASSES) == out and out.is_file()
    (tmp_path / "empty").mkdir()
    assert label_mosaic(out, d / "video.mp4", tmp_path / "empty", UAV_CLASSES) is None and not out.exists()
    label_mosaic(out, d / "video.mp4", d / "labels", UAV_CLASSES)
    assert label_mosaic(out, tmp_path / "missing.mp4", d / "labels", UAV_CLASSES) is None and not out.exists()


def test_label_mosaic_has_a_key_to_its_colours(tmp_path, flight):
    """Below the frames and their label maps, a swatch of each class shown, in its colour."""
    from localize.formats import read_image_rgb
    from localize.taxonomy import palette
    from pipelines.report import label_mosaic, legend_strip

    d, _ = flight
    out = label_mosaic(tmp_path / "m.png", d / "video.mp4", d / "labels", UAV_CLASSES)
    img = read_image_rgb(out)
    lab = read_label_png(sorted((d / "labels").glob("0*.png"))[0])
    frame_h = lab.shape[0]
    assert img.shape[0] > 2 * frame_h  # the key is a strip below the two rows
    key = img[2 * frame_h:]
    assert (key == 255).all(axis=2).mean() > 0.5  # white, with swatches and names
    pal = palette(UAV_CLASSES)
    # the classes of the frames the mosaic shows (evenly spaced, as label_mosaic picks them): each has its
    # swatch, and no other class has one
    files = sorted((d / "labels").glob("0*.png"))
    picked = [files[int(i)] for i in np.linspace(0, len(files) - 1, min(4, len(files)))]
    shown = {int(v) for p in picked for v in np.unique(read_label_png(p))} - {255}
    swatch = {tuple(c) for c in key.reshape(-1, 3)}
    assert len(shown) >= 2 and {tuple(pal[i]) for i in shown} <= swatch
    absent = {tuple(pal[i]) for i in set(range(len(UAV_CLASSES))) - shown}
    assert absent and not {c for c in absent if len(set(c)) > 1} & swatch  # (grey ones: the text and background)
    # a strip narrower than its names wraps onto more rows instead of drawing past the edge
    one_row = legend_strip(2000, UAV_CLASSES, range(7))
    wrapped = legend_strip(120, UAV_CLASSES, range(7))
    assert wrapped.shape[0] > one_row.shape[0] and wrapped.shape[1] == 120
    assert {tuple(pal[i]) for i in range(7)} <= {tuple(c) for c in one_row.reshape(-1, 3)}


def test_a_stage_stamp_describes_the_inputs_it_read_and_the_outputs_it_wrote(tmp_path):
    """An input edited while the stage ran, an output replaced afterwards (e.g. map.png by a separate
    segment-map run) or a damaged stamp: the stage is not up to date."""
    from pipelines.stages import Stage

    src, dst, out = tmp_path / "in.txt", tmp_path / "out.txt", tmp_path / "run"
    src.write_text("v1")

    def run_stage(edit_during=None):
        st = Stage("s", [src], [dst], {"p": 1})
        st.start(out)
        dst.write_text(src.read_text().upper())
        if edit_during:
            src.write_text(edit_during)
        st.finish(out)

    run_stage()
    assert Stage("s", [src], [dst], {"p": 1}).up_to_date(out)
    run_stage(edit_during="v2")  # the output was made from v1
    assert not Stage("s", [src], [dst], {"p": 1}).up_to_date(out)
    run_stage()
    assert Stage("s", [src], [dst], {"p": 1}).up_to_date(out)
    time.sleep(0.01)
    dst.write_text("someone else's output")
    assert not Stage("s", [src], [dst], {"p": 1}).up_to_date(out)
    run_stage()
    (out / ".stages" / "s.json").write_text("[]")
    assert not Stage("s", [src], [dst], {"p": 1}).up_to_date(out)
    (out / ".stages" / "s.json").write_bytes(b"\xff\xfe\x00")
    assert not Stage("s", [src], [dst], {"p": 1}).up_to_date(out)


def test_report_states_the_settings_and_notes_what_the_tables_do_not_say(tmp_path):
    """The report said 'Warnings: None' over a run that ended unconverged with a class weighing nothing,
    and named no setting of the localizer."""
    from pipelines.report import write_report

    cfg = load_pipeline_config(str(Path(__file__).resolve().parents[1] / "configs" / "pipeline" / "demo_dubai_tile8.yaml"))
    loc = {"frames": 10, "convergence_frame": 2, "convergence_time_s": 2.0, "ends_unconverged_at": 8, "rmse_m": 3.0,
           "class_reliability": {"building": 0.5, "vegetation": 0.0}, "class_coefficients": {"building": 0.8, "vegetation": 0.0},
           "frames_withheld": 3}
    result = {"total_seconds": 1.0, "warnings": [], "stages": [], "localize": loc}
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert f"Localizer: {cfg.localize.filter.n_particles} particles" in text and f"seed {cfg.seed}" in text
    assert "lost its confirmation at frame 8 and ends the flight unconverged" in text
    assert "3 frames the look-alike test confirmed are reported not converged: the labels barely fit" in text
    loc["ends_withheld"] = True  # the flight ends on withheld frames: the confirmation was not lost
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert "From frame 8 to the end the look-alike test kept its confirmation, but the labels barely fit" in text
    assert "lost its confirmation" not in text
    del loc["ends_withheld"]
    assert "Map class vegetation weighs nothing" in text and "building weigh" not in text
    assert "First convergence after 2.0 s" in text and "'converged': the share of the frames the filter claims converged" in text
    # outputs: run.json (written right after the report); an earlier run's reference folder is not this run's
    (tmp_path / "reference_true_labels").mkdir()
    cfg.reference_true_labels = False
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert "- `run.json`" in text and "reference_true_labels/" not in text
    assert "from a start near" not in text
    cfg.localize.init.start_lonlat, cfg.localize.init.start_yaw_deg = [55.2708, 25.2048], 90.0  # a start prior is a setting too
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert "from a start near lon 55.270800, lat 25.204800 (sigma 30 m), heading 90 deg (sigma 15 deg)" in text


# --------------------------------------------------------------------------- findings of the pipeline review
def _run(p, *over, **kw):
    return run_pipeline(load_pipeline_config(str(p), list(over)), str(p), progress=False, log=lambda s: None, **kw)


def test_the_reference_ignores_the_segmenters_reliability_and_its_edits(tmp_path, flight):
    """A confusion file set in the config weighed the true-label reference too, and editing it left the
    reference skipped with the old weights: true labels are right, so the reference uses none."""
    conf = tmp_path / "my_confusion.csv"
    write_confusion(conf, 0.6)
    p = _config(tmp_path, flight)
    over = [f"localize.observation.confusion={conf}", "reference_true_labels=true"]
    r = _run(p, *over)
    assert r["localize"]["class_reliability"] and "class_reliability" not in r["reference_true_labels"]
    assert "confusion: null" in (tmp_path / "out" / "reference_true_labels" / "localize_config.yaml").read_text()
    write_confusion(conf, 0.9)
    r2 = _run(p, *over)
    assert [s["status"] for s in r2["stages"]][2:4] == ["ran", "skipped"]  # localize redone, the reference needs not
    assert r2["localize"]["class_reliability"] != r["localize"]["class_reliability"]


def test_the_report_says_the_track_search_was_off_without_an_altitude(tmp_path, flight, monkeypatch, capsys):
    """search.enabled with telemetry without alt: the localizer turns it off with a warning that reached
    stderr only, and the report said 'track search on'. The warning is reported, also by a later run that
    skips the stage."""
    from localize.formats import Telemetry

    tel = read_telemetry(flight[0] / "telemetry.csv")
    assert tel.alt is not None
    write_telemetry(tmp_path / "noalt.csv", Telemetry(tel.frame, tel.t, tel.vx, tel.vy, tel.yaw_rate))
    p = _config(tmp_path, flight, telemetry=str(tmp_path / "noalt.csv"))
    for status in ("ran", "skipped"):
        r = _run(p, "localize.search.enabled=true")
        assert r["stages"][2]["status"] == status
        assert any("the track search needs a measured altitude" in w for w in r["warnings"]), r["warnings"]
        text = (tmp_path / "out" / "report.md").read_text()
        assert "track search off (asked for, but it needs a measured altitude and the telemetry has no measured altitude" in text
        assert "the track search needs a measured altitude" in text
    assert r["localize"]["track_search"] is False and "geojson" not in r["localize"]  # geojson: a stage of its own
    r = _run(p)
    assert "track search off," in (tmp_path / "out" / "report.md").read_text()
    # a stage that fails after the localizer warned: the warning is printed, not lost with the run
    monkeypatch.setattr("localize.plots.plot_errors", lambda *a, **k: (_ for _ in ()).throw(OSError(28, "disk full")))
    capsys.readouterr()
    with pytest.raises(OSError, match="disk full"):
        _run(p, "localize.search.enabled=true", "seed=7")
    assert "warning: search.enabled: the track search needs a measured altitude" in capsys.readouterr().err


def test_bad_localize_settings_fail_before_the_video_is_segmented(tmp_path, flight):
    """These failed only after the segment stage had run (minutes on a real video)."""
    from localize.formats import Telemetry

    d, ck = flight
    p = _config(tmp_path, flight)
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=rf"{re.escape(str(p))}: localize\.init\.margin_m: got 5000"):
        _run(p, "localize.init.margin_m=5000")
    assert not (out / "labels").exists()
    tel = read_telemetry(d / "telemetry.csv")
    write_telemetry(tmp_path / "noyaw.csv", Telemetry(tel.frame, tel.t, tel.vx, tel.vy, tel.yaw_rate, tel.alt))
    p2 = _config(tmp_path, flight, telemetry=str(tmp_path / "noyaw.csv"))
    with pytest.raises(FormatError, match=r"noyaw\.csv: config use_compass: true, but the telemetry has no yaw"):
        _run(p2, "localize.use_compass=true")
    assert not (out / "labels").exists()
    ck2 = tmp_path / "ck"
    shutil.copytree(ck, ck2)
    (ck2 / "confusion.csv").write_text("truth\\pred,roof\nroof,1,2\n")  # a malformed one, read by default
    with pytest.raises(ValueError, match=r"confusion\.csv"):
        _run(p, f"segment.checkpoint={ck2}")
    assert not (out / "labels").exists()
    with pytest.raises(ConfigError, match=r"inputs\.satellite_mpp: given without inputs\.satellite"):
        load_pipeline_config(str(p), ["inputs.satellite_mpp=2"])


def test_a_stage_that_fails_midway_leaves_the_previous_outputs_whole(tmp_path, flight, monkeypatch):
    """A plot that failed after poses.csv, poses.tum and metrics.json were rewritten (another seed) left
    them beside the previous run's summary, report and config.yaml."""
    p = _config(tmp_path, flight)
    _run(p)
    out = tmp_path / "out"
    before = {q.relative_to(out): q.read_bytes() for q in out.rglob("*")
              if q.is_file() and not q.is_symlink() and ".stages" not in q.parts}

    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("localize.plots.plot_errors", full_disk)
    with pytest.raises(OSError, match="No space left"):
        _run(p, "seed=7")
    after = {q.relative_to(out): q.read_bytes() for q in out.rglob("*")
             if q.is_file() and not q.is_symlink() and ".stages" not in q.parts}
    assert after == before  # config.yaml too: written with the report, at the end
    assert not [q for q in out.rglob(".staged-*")]  # its scratch folder is gone
    monkeypatch.undo()
    assert _run(p, "seed=7")["stages"][2]["status"] == "ran"  # and the next run redoes the stage


def test_outputs_of_an_earlier_run_that_this_one_does_not_make_are_removed(tmp_path, flight):
    """A poses.geojson from a run on a georeferenced map, and localize_input/ from a run whose telemetry
    did not match the video, were left beside this run's poses."""
    d, _ = flight
    tel = read_telemetry(d / "telemetry.csv")
    cut = type(tel)(tel.frame[:7], tel.t[:7], tel.vx[:7], tel.vy[:7], tel.yaw_rate[:7], tel.alt[:7])
    write_telemetry(tmp_path / "short.csv", cut)
    _run(_config(tmp_path, flight, telemetry=str(tmp_path / "short.csv")))
    out = tmp_path / "out"
    assert (out / "localize_input").is_dir()
    (out / "poses.geojson").write_text("{}")
    r = _run(_config(tmp_path, flight))
    assert [s["status"] for s in r["stages"] if s["stage"] == "geojson"] == ["not needed"]
    assert not (out / "poses.geojson").exists() and not (out / "localize_input").exists()


def test_equivalent_spellings_of_a_setting_do_not_redo_stages(tmp_path, flight):
    """segment.size written out as the camera's size redid the segmentation (the stamp hashed the raw key)."""
    p = _config(tmp_path, flight)
    _run(p)
    r = _run(p, "segment.size=[64,64]")
    assert [s["status"] for s in r["stages"]][1:3] == ["skipped", "skipped"]


def test_align_frames_names_what_is_missing_where(tmp_path):
    """A truncated video is not 'telemetry longer than the video', and telemetry that starts late has no
    'gaps'."""
    from localize.formats import Telemetry, list_label_frames, write_label_frame
    from pipelines.run import align_frames

    n = 10
    tel = Telemetry(np.arange(n), np.arange(n, dtype=float), np.ones(n), np.zeros(n), np.zeros(n))
    write_telemetry(tmp_path / "tel.csv", tel)
    lab = tmp_path / "labels"
    for k in range(6):
        write_label_frame(lab, k, np.zeros((6, 8), np.uint8))
    _, _, w = align_frames(tel, list_label_frames(lab), 1, (6, 8), tmp_path / "o1", tmp_path / "tel.csv", lab,
                           video_last=5, truncated=True)
    assert len(w) == 1 and "4 row(s) for frames 6..9 come after frame 5, where the video's decoding stopped" in w[0]
    late = Telemetry(np.arange(3, n), np.arange(3, n, dtype=float), np.ones(7), np.zeros(7), np.zeros(7))
    write_telemetry(tmp_path / "late.csv", late)
    for k in range(6, 10):
        write_label_frame(lab, k, np.zeros((6, 8), np.uint8))
    _, tel_path, w = align_frames(late, list_label_frames(lab), 1, (6, 8), tmp_path / "o2", tmp_path / "late.csv", lab)
    assert w == [f"{tmp_path / 'late.csv'}: no row for 3 segmented frame(s) [0, 1, 2] (3 before its first row (frame 3)); "
                 "those frames are not localized"]
    assert read_telemetry(tel_path).frame.tolist() == list(range(3, 10))
    # a gap: from a video, damaged frames; in a label folder (the reference's true labels), missing files
    (lab / "000004.png").unlink()
    _, _, w = align_frames(tel, list_label_frames(lab), 1, (6, 8), tmp_path / "o3", tmp_path / "tel.csv", lab)
    assert w == [f"{lab}: 1 telemetry frame(s) have no label frame (damaged or missing video frames) [4]: predict-only steps"]
    _, _, w = align_frames(tel, list_label_frames(lab), 1, (6, 8), tmp_path / "o4", tmp_path / "tel.csv", lab,
                           gap_cause="missing from inputs.gt_labels")
    assert w == [f"{lab}: 1 telemetry frame(s) have no label frame (missing from inputs.gt_labels) [4]: predict-only steps"]


def test_the_report_stage_time_holds_the_label_mosaic(tmp_path, flight, monkeypatch):
    """The mosaic (it decodes video frames) was made after the report's time and the total were taken.
    The run's clock stands still but for the mosaic, which takes 100 s of it."""
    import types

    import pipelines.report as report
    import pipelines.run as run
    import pipelines.stages as stages

    clock = [1000.0]
    for module in (run, stages):  # the stages' clocks (their start) and the run's
        monkeypatch.setattr(module, "time", types.SimpleNamespace(perf_counter=lambda: clock[0], strftime=time.strftime))
    real = report.label_mosaic

    def slow(*a, **k):
        clock[0] += 100.0
        return real(*a, **k)

    monkeypatch.setattr(report, "label_mosaic", slow)
    r = _run(_config(tmp_path, flight))
    assert r["stages"][-1]["stage"] == "report" and r["stages"][-1]["seconds"] == 100.0
    assert r["total_seconds"] == 100.0


def test_report_says_why_a_class_weighs_nothing(tmp_path):
    """class_alpha 0 is the user's choice: the report blamed the segmenter's validation set for it."""
    from pipelines.report import write_report

    cfg = load_pipeline_config(str(Path(__file__).resolve().parents[1] / "configs" / "pipeline" / "demo_dubai_tile8.yaml"),
                               ["localize.observation.class_alpha.road=0"])
    loc = {"frames": 10, "class_reliability": {"building": 0.5, "vegetation": 0.0},
           "class_coefficients": {"building": 0.8, "vegetation": 0.0, "road": 0.0, "ground": 1.0}}
    result = {"total_seconds": 1.0, "warnings": [], "stages": [], "localize": loc}
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert "Map class road weighs nothing: `localize.observation.class_alpha` sets it to 0." in text
    assert "Map class vegetation weighs nothing: the UAV segmenter's predictions of it are never right" in text
    # a reliability the user set to 0 is the user's too (review finding)
    cfg = load_pipeline_config(str(Path(__file__).resolve().parents[1] / "configs" / "pipeline" / "demo_dubai_tile8.yaml"),
                               ["localize.observation.class_reliability.vegetation=0"])
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert "Map class vegetation weighs nothing: `localize.observation.class_reliability` sets it to 0." in text
    assert "never right" not in text
    # the track search off because the config does not use the telemetry's altitude: said so
    cfg = load_pipeline_config(str(Path(__file__).resolve().parents[1] / "configs" / "pipeline" / "demo_dubai_tile8.yaml"),
                               ["localize.use_telemetry_alt=false"])
    result["localize"] = {**loc, "track_search": False}
    text = write_report(tmp_path / "report.md", cfg, result, tmp_path / "none.mp4", tmp_path / "labels", "c.yaml").read_text()
    assert "track search off (asked for, but it needs a measured altitude and localize.use_telemetry_alt is false" in text


def test_stage_reuse_review_findings(tmp_path, flight, monkeypatch):
    """From a review of the stage stamps: label frames copied into OUT/labels after a finished run were
    resumed as done and stamped as the segmenter's; the run's own folder as an input was accepted; a
    stage that replaced its outputs followed by one that failed left the last run's report.md and
    run.json describing the old outputs."""
    d, ck = flight
    p = _config(tmp_path, flight)
    _run(p)
    out = tmp_path / "out"
    labels = out / "labels"
    made = {k: read_label_png(f) for k, f in list_label_frames(labels).items()}
    true = list_label_frames(d / "labels")
    for k in (2, 5):  # the flight's true frames over two of the segmenter's
        shutil.copy(true[k], labels / true[k].name)
    assert any(not np.array_equal(read_label_png(labels / true[k].name), made[k]) for k in (2, 5))
    r = _run(p)
    assert r["stages"][1]["status"] == "ran" and r["stages"][1]["note"].startswith("2 segmented, 8 resumed")
    for k in (2, 5):
        np.testing.assert_array_equal(read_label_png(labels / true[k].name), made[k])
    # the run's own folder as an input folder (true frames put there): refused before anything is written
    for f in true.values():
        shutil.copy(f, out / f.name)
    with pytest.raises(FormatError, match=r"inputs.gt_labels: .* is in .*out that this run writes"):
        _run(p, f"inputs.gt_labels={out}")
    for f in true.values():
        (out / f.name).unlink()
    # the localize stage reruns (another seed) and the reference stage then fails: no report of the old run
    assert (out / "report.md").is_file() and (out / "run.json").is_file()

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    import pipelines.run as R

    real = R._localize_stage
    calls = []

    def second_fails(*a, **k):
        calls.append(a[0])
        if len(calls) == 2:
            broken()
        return real(*a, **k)

    monkeypatch.setattr(R, "_localize_stage", second_fails)
    with pytest.raises(OSError, match="No space left"):
        _run(p, "seed=11", "reference_true_labels=true")
    assert calls[0] == "localize" and not (out / "report.md").exists() and not (out / "run.json").exists()


def test_the_files_gdal_reads_beside_a_geotiff_are_inputs(tmp_path):
    """GDAL takes georeference and nodata from X.tif.aux.xml and world files too: editing one must redo
    the stages that read the image (they were not fingerprinted)."""
    from pipelines.run import gdal_sidecars

    tif = tmp_path / "sat.tif"
    tif.write_bytes(b"")
    assert gdal_sidecars(tif) == []
    (tmp_path / "sat.tif.aux.xml").write_text("<PAMDataset/>")
    (tmp_path / "sat.tfw").write_text("1\n0\n0\n-1\n0\n0\n")
    assert gdal_sidecars(tif) == [tmp_path / "sat.tif.aux.xml", tmp_path / "sat.tfw"]
    assert gdal_sidecars(tmp_path / "map.png") == []


def test_an_empty_out_dir_is_refused(tmp_path, flight):
    """out_dir '' is the current folder: the run's outputs (labels/, report.md, ...) would land among the
    user's files."""
    p = _config(tmp_path, flight)
    with pytest.raises(ConfigError, match=r"out_dir: got '', expected the folder the run writes"):
        load_pipeline_config(str(p), ["out_dir=''"])
