"""The demo's pieces that can be checked quickly: its training data never come from tile 8."""

from __future__ import annotations

import csv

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
    write_dubai_uav_split(out, pairs, 6, seed=0, camera=Camera(64, 64, 60.0), progress=False)  # complete: not redone
    assert (out / "index.csv").stat().st_mtime_ns == first
    with pytest.raises(FileNotFoundError, match="tile99"):
        dubai_pairs(DUBAI_ROOT, [99])
