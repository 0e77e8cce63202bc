"""The demo's pieces that can be checked quickly: its training data never come from tile 8."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from localize.formats import Camera, read_image_rgb, read_label_png
from localize.taxonomy import IGNORE, UAV_CLASSES
from pipelines import demo
from pipelines.demo_data import DUBAI_ROOT, dubai_pairs, write_dubai_sat_split, write_dubai_uav_split


def test_demo_trains_on_other_tiles_than_it_localizes_on():
    assert 8 not in demo.TRAIN_TILES
    from localize.taxonomy import SAT_CLASSES
    from pipelines.config import load_pipeline_config
    from seg.config import load_seg_config

    seg = load_seg_config(str(demo.SEG_CONFIG))
    sat = load_seg_config(str(demo.MAP_CONFIG))
    pipe = load_pipeline_config(str(demo.PIPE_CONFIG))
    assert seg.classes == pipe.segment.classes == list(UAV_CLASSES)
    assert pipe.segment.checkpoint.rstrip("/").endswith(seg.run)
    # the map is the U-Net's segmentation of the tile 8 image; the dataset's mask only scores it
    assert sat.classes == pipe.map_segment.classes == list(SAT_CLASSES)
    assert pipe.map_segment.checkpoint.rstrip("/").endswith(sat.run)
    assert pipe.inputs.map is None and pipe.inputs.satellite.endswith("tile8_part3.jpg") and pipe.inputs.gt_map
    assert pipe.localize.mapping["water"] == "auto"  # the U-Net map has no water (documented in the config)
    assert sat.data.train == [seg.data.train[0]] and sat.data.val == [seg.data.val[0]]


@pytest.mark.skipif(not (DUBAI_ROOT / "tile2").is_dir(), reason="../shared/data/dubai-mbrsc not present")
def test_demo_satellite_split_holds_out_part_9_and_never_tile_8(tmp_path):
    tr, va = demo._split_parts(DUBAI_ROOT)
    assert tr and va and not any(p[2].startswith("tile8/") for p in tr + va)
    assert all(p[2].endswith(demo.HELD_OUT_PART) for p in va) and not any(p[2].endswith(demo.HELD_OUT_PART) for p in tr)
    out = write_dubai_sat_split(tmp_path / "sat" / "train", tr[:2])
    rows = list(csv.DictReader(open(out / "index.csv")))
    assert [r["part"] for r in rows] == [p[2] for p in tr[:2]]
    for r, (img, mask, _) in zip(rows, tr[:2]):
        assert (out / "images" / (r["stem"] + ".jpg")).read_bytes() == img.read_bytes()
        assert (out / "masks" / (r["stem"] + ".png")).read_bytes() == mask.read_bytes()
    assert [p.name for p in (tmp_path / "sat").iterdir()] == ["train"]  # no temporary folder left behind
    first = (out / "index.csv").stat().st_mtime_ns
    write_dubai_sat_split(out, tr[:2])  # complete, same parts: kept as it is
    assert (out / "index.csv").stat().st_mtime_ns == first
    (out / "images" / (rows[0]["stem"] + ".jpg")).unlink()  # a broken split is built again
    write_dubai_sat_split(out, tr[:2])
    assert (out / "images" / (rows[0]["stem"] + ".jpg")).read_bytes() == tr[0][0].read_bytes()
    write_dubai_sat_split(out, tr[:3])  # other parts: built again with them
    assert [r["part"] for r in csv.DictReader(open(out / "index.csv"))] == [p[2] for p in tr[:3]]


@pytest.mark.skipif(not (DUBAI_ROOT / "tile2").is_dir(), reason="../shared/data/dubai-mbrsc not present")
def test_dubai_uav_split_renders_frames_and_masks(tmp_path):
    pairs = dubai_pairs(DUBAI_ROOT, [2])[:2]
    out = write_dubai_uav_split(tmp_path / "train", pairs, 6, seed=0, camera=Camera(64, 64, 60.0),
                                altitude=(100.0, 120.0), progress=False)
    rows = list(csv.DictReader(open(out / "index.csv")))
    assert len(rows) == 6 and all(r["part"].startswith("tile2/") for r in rows)
    for r in rows:
        img = read_image_rgb(out / "images" / r["file"])
        mask = read_label_png(out / "masks" / r["file"], len(UAV_CLASSES))
        assert img.shape == (64, 64, 3) and mask.shape == (64, 64)
        assert np.all((mask < len(UAV_CLASSES)) | (mask == IGNORE))
    first = (out / "index.csv").stat().st_mtime_ns
    write_dubai_uav_split(out, pairs, 6, seed=0, camera=Camera(64, 64, 60.0), altitude=(100.0, 120.0),
                          progress=False)  # complete, the same recipe: not redone
    assert (out / "index.csv").stat().st_mtime_ns == first
    other = dubai_pairs(DUBAI_ROOT, [3])[:1]  # a finished split of other parts is rendered again, not reused
    write_dubai_uav_split(out, other, 4, seed=0, camera=Camera(64, 64, 60.0), altitude=(100.0, 120.0), progress=False)
    rows = list(csv.DictReader(open(out / "index.csv")))
    assert len(rows) == 4 and all(r["part"].startswith("tile3/") for r in rows)
    assert sorted(p.name for p in (out / "images").iterdir()) == [r["file"] for r in rows]
    with pytest.raises(FileNotFoundError, match=r"tile99/images: no Dubai images \(expected image_part_00N\.jpg"):
        dubai_pairs(DUBAI_ROOT, [99])


def _fake_dubai(root, size=96, seed=0):
    """Tiles 1-7, parts 001 and 009 each: random RGB images and colour masks in the dataset's palette."""
    import cv2

    rng = np.random.default_rng(seed)
    colours = [(0x3C, 0x10, 0x98), (0x84, 0x29, 0xF6), (0x6E, 0xC1, 0xE4), (0xFE, 0xDD, 0x3A)]
    for t in range(1, 8):
        for part in ("image_part_001", "image_part_009"):
            d = root / f"tile{t}"
            (d / "images").mkdir(parents=True, exist_ok=True)
            (d / "masks").mkdir(parents=True, exist_ok=True)
            cls = np.kron(rng.integers(0, 4, (size // 16, size // 16)), np.ones((16, 16), int))
            mask = np.array(colours, np.uint8)[cls]
            img = (mask.astype(int) * 0.6 + rng.integers(0, 60, mask.shape)).astype(np.uint8)
            cv2.imwrite(str(d / "images" / f"{part}.jpg"), img[:, :, ::-1])
            cv2.imwrite(str(d / "masks" / f"{part}.png"), mask[:, :, ::-1])
    return root


def test_both_demo_segmenters_get_their_data_from_tiles_1_to_7_only(tmp_path, monkeypatch):
    """What the demo's two trainings render or copy (train and validation) comes from tiles 1-7, part 9 of
    each the validation, never from tile 8, which the demo localizes on, even with tile 8 in the folder."""
    import shutil

    import pipelines.demo_data as dd

    root = _fake_dubai(tmp_path / "dubai")
    shutil.copytree(root / "tile1", root / "tile8")
    seen: dict = {"uav": [], "sat": []}
    monkeypatch.setattr(dd, "write_dubai_uav_split", lambda out, pairs, *a, **k: seen["uav"].append(list(pairs)))
    monkeypatch.setattr(dd, "write_dubai_sat_split", lambda out, pairs, *a, **k: seen["sat"].append(list(pairs)))

    def prepare_only(config, prepare, what, retrain, progress, log, check=None):
        from seg import load_seg_config

        if check is not None:
            check()
        prepare(load_seg_config(str(config), [f"out_dir={tmp_path / 'ck'}"]))
        return tmp_path / "ck", 0.0

    monkeypatch.setattr(demo, "_train_if_missing", prepare_only)
    demo.ensure_checkpoint(dubai_root=root, progress=False, log=lambda *a: None)
    demo.ensure_map_checkpoint(dubai_root=root, progress=False, log=lambda *a: None)
    for kind in ("uav", "sat"):
        train, val = ([name for _, _, name in pairs] for pairs in seen[kind])
        assert {n.split("/")[0] for n in train + val} == {f"tile{t}" for t in range(1, 8)}, kind
        assert val and all(n.endswith(demo.HELD_OUT_PART) for n in val), kind
        assert train and not any(n.endswith(demo.HELD_OUT_PART) for n in train), kind


@pytest.mark.slow
def test_demo_map_segmenter_trains_once_from_its_config_format(tmp_path):
    """The demo's U-Net path end to end on a tiny model: split folders, RGB palette masks, training,
    weights reused on the next call, trained again with retrain."""
    import yaml

    from seg.checkpoint import read_classes

    full = yaml.safe_load(demo.MAP_CONFIG.read_text())
    cfg = dict(full, run="tiny_sat_demo", out_dir=str(tmp_path / "ck"),
               model={"name": "unet", "encoder": "mobilenet_v2", "encoder_depth": 3, "decoder_channels": [16, 16, 16]},
               stages=[{"epochs": 1, "batch_size": 2, "lr": 0.003}],
               trainer={"num_threads": 1, "progress_bar": False, "val_every_n_epochs": 100, "select": "last"})
    cfg["data"] = dict(full["data"], root=str(tmp_path / "sat"), crop_size=64, samples_per_epoch=4, val_tile=96, cache=False)
    cfg.pop("augment")
    p = tmp_path / "map.yaml"
    p.write_text(yaml.safe_dump(cfg))
    fake = _fake_dubai(tmp_path / "dubai")
    logs = []
    run_dir, secs = demo.ensure_map_checkpoint(p, dubai_root=fake, progress=False, log=logs.append)
    assert secs > 0 and (run_dir / "model.safetensors").is_file() and read_classes(run_dir) == list(full["classes"])
    names = lambda split: sorted(q.name for q in (tmp_path / "sat" / split / "images").iterdir())  # noqa: E731
    assert names("train") == [f"tile{t}_image_part_001.jpg" for t in range(1, 8)]
    assert names("val") == [f"tile{t}_image_part_009.jpg" for t in range(1, 8)]
    assert any("satellite segmenter" in line for line in logs)
    stamp = (run_dir / "model.safetensors").stat().st_mtime_ns
    assert demo.ensure_map_checkpoint(p, dubai_root=fake, progress=False, log=logs.append) == (run_dir, 0.0)
    assert (run_dir / "model.safetensors").stat().st_mtime_ns == stamp
    _, secs = demo.ensure_map_checkpoint(p, dubai_root=fake, retrain=True, progress=False, log=logs.append)
    assert secs > 0 and (run_dir / "model.safetensors").stat().st_mtime_ns != stamp


def test_demo_retrains_a_checkpoint_made_under_other_settings(tmp_path, monkeypatch):
    """Weights are reused only when their config.yaml matches the demo config (runtime keys aside)."""
    import seg
    from localize.schema import dump_config
    from seg.config import load_seg_config

    src = demo.ROOT / "configs" / "seg" / "unet_tiny_toy3-64.yaml"
    config = tmp_path / "demo_seg.yaml"
    config.write_text(src.read_text() + f"\nout_dir: {tmp_path / 'ck'}\n")
    cfg = load_seg_config(str(config))
    cfg.run_dir.mkdir(parents=True)
    (cfg.run_dir / "model.safetensors").write_bytes(b"w")
    calls = []
    monkeypatch.setattr(seg, "train", lambda c, resume=False, progress=None: calls.append(c.run) or {})
    logs = []
    dump_config(load_seg_config(str(config), ["trainer.max_time=00:00:09:00"]), cfg.run_dir / "config.yaml")
    assert demo._train_if_missing(config, lambda c: None, "net", False, False, logs.append)[1] == 0.0
    assert not calls  # only a runtime key differs: reused
    dump_config(load_seg_config(str(config), ["loss.dice_weight=0.5"]), cfg.run_dir / "config.yaml")
    demo._train_if_missing(config, lambda c: None, "net", False, False, logs.append)
    assert calls == [cfg.run] and any("loss.dice_weight: 0.5 -> 0.0" in m and "training it again" in m for m in logs)


def test_demo_verdict_says_why_a_result_missed_its_target():
    """The demo reads its own result aloud: nothing when the target is met; otherwise whether it reported
    no pose or a confident wrong one, and what the true-label reference says about the cause."""
    ref = {"recall10": 0.862, "convergence_frame": 5}
    seg = {"pixel_accuracy": 0.747}
    met = {"convergence_frame": 61, "recall10": 1.0, "converged_wrong_fraction": 0.0}
    assert demo.demo_verdict(met, ref, seg) is None
    wrong = {"convergence_frame": 81, "recall10": 0.0, "converged_wrong_fraction": 1.0}
    v = demo.demo_verdict(wrong, ref, seg)
    assert "missed its Recall@10m target (95%): 0.0% from frame 81" in v
    assert "100% of its converged frames are more than 50 m off" in v
    assert "86.2% from frame 5, under the target too: the map (or the flight) limits it" in v
    assert "and the UAV segmenter (its labels 74.7% right) costs the rest." in v
    good_ref = demo.demo_verdict(wrong, {"recall10": 0.99, "convergence_frame": 5}, seg)
    assert "99.0% from frame 5: the gap is the UAV segmenter's (its labels 74.7% right)." in good_ref
    short = demo.demo_verdict({"convergence_frame": 70, "recall10": 0.9, "converged_wrong_fraction": 0.0}, {}, None)
    assert "90.0%" in short and "50 m off" not in short and "true label" not in short
    no_gap = demo.demo_verdict({"convergence_frame": 70, "recall10": 0.9, "converged_wrong_fraction": 0.0},
                               {"recall10": 0.85, "convergence_frame": 9}, seg)
    assert "85.0% from frame 9, no better: the map" in no_gap and "segmenter's (" not in no_gap
    never = demo.demo_verdict({"convergence_frame": None, "recall10": None}, {"recall10": None,
                                                                                "convergence_frame": None}, seg)
    assert never.startswith("the localizer never declared convergence") and "does not converge either" in never


def test_demo_renders_only_its_own_flight(tmp_path, monkeypatch):
    """inputs.video pointed at the user's own flight: the demo must not render its flight over it."""
    import argparse

    import pipelines.run as run

    monkeypatch.chdir(demo.ROOT)  # demo.main works in the project root; restored after the test
    rendered, ran = [], []
    roots = []
    monkeypatch.setattr(demo, "ensure_checkpoint", lambda **k: roots.append(k["dubai_root"]) or (tmp_path / "ck", 0.0))
    monkeypatch.setattr(demo, "ensure_map_checkpoint", lambda **k: roots.append(k["dubai_root"]) or (tmp_path / "mck", 0.0))
    monkeypatch.setattr(demo, "ensure_flight", lambda out, *a, **k: rendered.append(Path(out)))

    def fake_run(cfg, *a, **k):
        ran.append(cfg.inputs.video)
        raise RuntimeError("stop here")

    monkeypatch.setattr(run, "run_pipeline", fake_run)
    p = argparse.ArgumentParser()
    demo.add_arguments(p)
    user = tmp_path / "userflight" / "video.mp4"
    for overrides, want in (([], True), ([f"inputs.video={user}"], False)):
        rendered.clear()
        with pytest.raises(RuntimeError, match="stop here"):
            demo.main(p.parse_args(["--no-progress", *overrides]))
        assert bool(rendered) == want, (overrides, rendered)
    assert ran[-1] == str(user) and not (tmp_path / "userflight").exists()
    roots.clear()  # --dubai-root reaches both trainings
    with pytest.raises(RuntimeError, match="stop here"):
        demo.main(p.parse_args(["--no-progress", "--dubai-root", str(tmp_path / "dubai")]))
    assert roots == [tmp_path / "dubai"] * 2


def test_demo_outside_a_source_checkout_says_so_and_stays_where_it_is(tmp_path, monkeypatch):
    """A built package has no configs/: the demo must say it needs the checkout, not chdir into site-packages."""
    import argparse
    import os

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(demo, "PIPE_CONFIG", tmp_path / "site-packages" / "configs" / "pipeline" / "demo.yaml")
    p = argparse.ArgumentParser()
    demo.add_arguments(p)
    with pytest.raises(FileNotFoundError, match=r"demo\.yaml not found: the demo runs in a source checkout.*pip install -e"):
        demo.main(p.parse_args(["--no-progress"]))
    assert Path(os.getcwd()) == tmp_path and not (tmp_path / "runs").exists()
