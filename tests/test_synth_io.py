"""Dubai converter, noise and map-change models, flight folders, datasets, contact sheets, CLI help."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

from localize.formats import (FormatError, list_label_frames, read_camera, read_gt, read_image_rgb, read_label_frame,
                              read_map, read_telemetry, check_frames_match)
from localize.taxonomy import IGNORE, UAV_CLASSES, WORLD_CLASSES
from pipelines.synth import SegNoise, change_map, load_dubai_tile8, make_city, make_flight, write_flight
from pipelines.synth.dubai import DUBAI_PALETTE, TILE8_IMAGE, TILE8_MASK, convert_dubai, write_dubai


@pytest.fixture(scope="module")
def tile8():
    return load_dubai_tile8()


def test_dubai_round_trip(tile8, tmp_path):
    smap, rgb = tile8
    assert smap.labels.shape == (1479, 2149) and rgb.shape == (1479, 2149, 3)
    assert smap.classes == WORLD_CLASSES and smap.meters_per_pixel == 1.0
    mask = read_image_rgb(TILE8_MASK)
    # every pixel's class is the palette's class of its colour
    for colour, name in DUBAI_PALETTE.items():
        sel = np.all(mask == colour, axis=-1)
        expect = IGNORE if name is None else WORLD_CLASSES.index(name)
        assert np.all(smap.labels[sel] == expect), colour
    assert set(np.unique(smap.labels).tolist()) == {0, 1, 2, 3, 4, IGNORE}
    write_dubai(tmp_path / "map.png", TILE8_IMAGE, TILE8_MASK)
    back = read_map(tmp_path / "map.png")
    np.testing.assert_array_equal(back.labels, smap.labels)
    assert back.classes == smap.classes and back.meters_per_pixel == 1.0
    np.testing.assert_array_equal(read_image_rgb(tmp_path / "map_rgb.png"), rgb)
    np.testing.assert_array_equal(rgb, read_image_rgb(TILE8_IMAGE))  # at its own 1 m/px: the image itself
    ign, _ = convert_dubai(TILE8_IMAGE, TILE8_MASK, mpp=0.5, water="ignore")
    assert ign.meters_per_pixel == 0.5 and not np.any(ign.labels == WORLD_CLASSES.index("water"))
    assert np.all(ign.labels[smap.labels == WORLD_CLASSES.index("water")] == IGNORE)
    # water ignored: the map has the four satellite classes, not an empty water class (where the
    # localizer's 'water: auto' mapping would send the UAV's water)
    from localize.taxonomy import SAT_CLASSES

    assert ign.classes == SAT_CLASSES


def test_dubai_unknown_colour_is_a_clear_error(tmp_path):
    mask = read_image_rgb(TILE8_MASK)[:100, :120].copy()
    img = read_image_rgb(TILE8_IMAGE)[:100, :120]
    mask[10:12, 20:23] = (1, 2, 3)
    cv2.imwrite(str(tmp_path / "m.png"), mask[..., ::-1])
    cv2.imwrite(str(tmp_path / "i.png"), img[..., ::-1])
    with pytest.raises(FormatError) as e:
        convert_dubai(tmp_path / "i.png", tmp_path / "m.png")
    msg = str(e.value)
    assert "m.png" in msg and "#010203" in msg and "6 pixel" in msg and "row 10, col 20" in msg


@pytest.mark.parametrize("preset", ["light", "medium", "strong"])
def test_noise_presets_change_about_the_expected_fraction(preset):
    city = make_city(300, 300, seed=1, rgb=False)
    from pipelines.synth.render import world_to_uav_lut

    lab = world_to_uav_lut(city.map.classes)[city.map.labels]
    noise = SegNoise.preset(preset)
    out = noise.apply(lab, np.random.default_rng(0))
    changed = (out != lab).mean()
    expected = noise.confusion + noise.drop + noise.spurious
    # blobs overlap and boundary shifts add changes: between half the blob share and that plus the boundaries
    assert 0.5 * expected < changed < expected + 0.08 * noise.boundary_px
    assert abs((out == IGNORE).mean() - noise.drop) < 0.5 * noise.drop + 0.005
    np.testing.assert_array_equal(out, noise.apply(lab, np.random.default_rng(0)))
    np.testing.assert_array_equal(SegNoise.preset("none").apply(lab, np.random.default_rng(0)), lab)


@pytest.mark.parametrize("kw, lo, hi", [
    ({"confusion": 0.05}, 0.045, 0.055), ({"confusion": 0.15}, 0.135, 0.165),  # pixels relabelled: that fraction
    ({"drop": 0.05}, 0.045, 0.055),                                          # pixels set unknown: that fraction
    ({"spurious": 0.05}, 0.03, 0.05), ({"spurious": 0.15}, 0.09, 0.15),     # blobs: overlapping, some on their own class
])
def test_each_noise_component_changes_its_own_fraction(kw, lo, hi):
    """Each component alone, so that a preset test cannot pass with one of them switched off."""
    from pipelines.synth.render import world_to_uav_lut

    city = make_city(300, 300, seed=1, rgb=False)
    lab = world_to_uav_lut(city.map.classes)[city.map.labels]
    out = SegNoise(**kw).apply(lab, np.random.default_rng(0))
    changed = (out != lab).mean()
    assert lo <= changed <= hi, changed
    unknown = (out == IGNORE).mean() - (lab == IGNORE).mean()
    assert (unknown > 0.04) == ("drop" in kw)  # only drop makes pixels unknown


def test_noise_strength_is_ordered():
    city = make_city(300, 300, seed=2, rgb=False)
    lab = city.map.labels
    fr = [(SegNoise.preset(p).apply(lab, np.random.default_rng(3), WORLD_CLASSES) != lab).mean() for p in ("light", "medium", "strong")]
    assert fr[0] < fr[1] < fr[2]


def test_map_change_adds_and_removes_the_right_number():
    city = make_city(500, 600, seed=4, rgb=False)
    b = WORLD_CLASSES.index("building")
    n0 = cv2.connectedComponents((city.map.labels == b).astype(np.uint8), connectivity=4)[0] - 1
    changed, info = change_map(city.map, np.random.default_rng(0), fraction=0.2, add_share=0.5)
    n1 = cv2.connectedComponents((changed.labels == b).astype(np.uint8), connectivity=4)[0] - 1
    assert info["buildings"] == n0
    assert info["removed"] == round(round(0.2 * n0) * 0.5) and info["added"] == round(0.2 * n0) - info["removed"]
    assert n1 == n0 - info["removed"] + info["added"]
    # only building <-> ground changed
    diff = changed.labels != city.map.labels
    assert set(np.unique(city.map.labels[diff])) <= {b, 1} and set(np.unique(changed.labels[diff])) <= {b, 1}


def test_write_flight_reads_back(tmp_path):
    from localize.formats import Camera

    city = make_city(400, 400, seed=5)
    cam = Camera(96, 64, 60.0)
    gt, tel = make_flight(city.map, 5, seed=0, altitude=100.0, camera=cam)
    out = write_flight(tmp_path / "f", city.map, cam, gt, tel, heights=city.heights, rgb_map=city.rgb,
                       vehicles=city.vehicles, seg_noise="light", rng=np.random.default_rng(0), progress=False)
    for name in ("telemetry.csv", "gt.csv", "camera.yaml", "map.png", "map.yaml", "map_rgb.png", "video.mp4", "flight.yaml"):
        assert (out / name).is_file(), name
    frames = list_label_frames(out / "labels")
    tel2 = read_telemetry(out / "telemetry.csv")
    check_frames_match(tel2, frames, out / "telemetry.csv", out / "labels")
    assert read_camera(out / "camera.yaml") == cam
    gt2 = read_gt(out / "gt.csv")
    np.testing.assert_allclose(gt2.poses, gt.poses)
    np.testing.assert_allclose(tel2.vx, tel.vx)
    assert read_map(out / "map.png").classes == WORLD_CLASSES
    lab = read_label_frame(frames[3], len(UAV_CLASSES))
    assert lab.shape == (64, 96)
    import yaml

    names = yaml.safe_load((out / "flight.yaml").read_text())["label_classes"]  # what the label ids mean
    assert names == {**dict(enumerate(UAV_CLASSES)), 255: "unknown"}
    assert read_image_rgb(out / "rgb" / "000003.png").shape == (64, 96, 3)
    assert (out / "video.mp4").stat().st_mode & 0o777 == 0o644  # readable by others, as the flight's other files
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    cap.release()
    from pipelines.synth import contact_sheet_from_flight

    p = contact_sheet_from_flight(out, tmp_path / "cs.png", n=2)
    assert read_image_rgb(p).shape[0] > 200
    # the labels' noise does not depend on whether RGB frames are rendered (their noise has its own stream)
    bare = write_flight(tmp_path / "g", city.map, cam, gt, tel, heights=city.heights, vehicles=city.vehicles,
                        seg_noise="light", rng=np.random.default_rng(0), video=False, progress=False)
    for f in frames.values():
        np.testing.assert_array_equal(read_label_frame(bare / "labels" / f.name, len(UAV_CLASSES)),
                                      read_label_frame(f, len(UAV_CLASSES)))
    # rewritten without RGB into the same folder: no rgb/ folder left to say there are RGB frames
    write_flight(out, city.map, cam, gt, tel, heights=city.heights, vehicles=city.vehicles, video=False, progress=False)
    assert not (out / "rgb").exists() and not (out / "video.mp4").exists() and not (out / "map_rgb.png").exists()
    assert read_image_rgb(contact_sheet_from_flight(out, tmp_path / "cs2.png", n=2)).shape[0] > 100
    # a flight lower than the tallest building in view: it failed at that frame, leaving new frames beside
    # the earlier flight's telemetry; now the frame is named and the earlier flight stays whole
    before = {p.name: p.read_bytes() for p in (out / "labels").iterdir()}
    from localize.formats import Telemetry, Trajectory

    r, c = np.unravel_index(np.argmax(city.heights), city.heights.shape)  # hovering over the tallest building
    n = 3
    low_gt = Trajectory(np.arange(n), np.full(n, c + 0.5), np.full(n, r + 0.5), np.full(n, 20.0), np.zeros(n))
    low_tel = Telemetry(np.arange(n), np.arange(n, dtype=float), np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, 20.0))
    with pytest.raises(ValueError, match=r"frame \d+: altitude .* m is not above the tallest building .* nothing was "
                                         r"written"):
        write_flight(out, city.map, cam, low_gt, low_tel, heights=city.heights, video=False, progress=False)
    assert {p.name: p.read_bytes() for p in (out / "labels").iterdir()} == before
    # a render that fails half-way (here: a full disk at the 4th frame) leaves the earlier flight whole
    import localize.formats as F
    import pipelines.synth.writer as W

    real, calls = F.write_label_frame, []

    def flaky(folder, f, lab):
        calls.append(f)
        if len(calls) == 4:
            raise OSError("disk full")
        return real(folder, f, lab)

    W.write_label_frame = flaky
    try:
        gt3, tel3 = make_flight(city.map, 9, seed=2, altitude=100.0, camera=cam)
        with pytest.raises(OSError, match="disk full"):
            write_flight(out, city.map, cam, gt3, tel3, heights=city.heights, video=False, progress=False)
    finally:
        W.write_label_frame = real
    assert {p.name: p.read_bytes() for p in (out / "labels").iterdir()} == before
    np.testing.assert_allclose(read_gt(out / "gt.csv").poses, gt.poses)
    assert not [p for p in out.iterdir() if p.name.startswith(".staged-")]


def test_datasets(tmp_path):
    from pipelines.synth import write_sat_dataset, write_uav_dataset

    write_sat_dataset(tmp_path / "sat", 3, seed=0, tile=64, city_size=(256, 256), tiles_per_city=2, progress=False)
    m = cv2.imread(str(tmp_path / "sat" / "masks" / "000002.png"), cv2.IMREAD_UNCHANGED)
    assert m.shape == (64, 64) and set(np.unique(m).tolist()) <= {0, 1, 2, 3, 255}
    assert read_image_rgb(tmp_path / "sat" / "images" / "000000.png").shape == (64, 64, 3)
    write_uav_dataset(tmp_path / "uav", 2, seed=0, size=(48, 64), city_size=(400, 400), altitude=(80, 120), progress=False)
    m = cv2.imread(str(tmp_path / "uav" / "masks" / "000001.png"), cv2.IMREAD_UNCHANGED)
    assert m.shape == (48, 64) and m.max() < len(UAV_CLASSES)
    assert (tmp_path / "uav" / "classes.yaml").is_file() and (tmp_path / "uav" / "index.csv").is_file()
    # a smaller rewrite into the same folder leaves no sample of the earlier one behind (training reads them all)
    write_sat_dataset(tmp_path / "sat", 1, seed=7, tile=64, city_size=(256, 256), tiles_per_city=2, progress=False)
    for sub in ("images", "masks"):
        assert sorted(p.name for p in (tmp_path / "sat" / sub).iterdir()) == ["000000.png"]
    assert (tmp_path / "sat" / "index.csv").read_text().count("\n") == 2  # header + one row
    # a write that fails part-way (frames below the city's tallest building) leaves the earlier dataset as it
    # was: its frames beside new ones would all be trained on
    before = {p.name: p.read_bytes() for p in (tmp_path / "uav" / "images").iterdir()}
    index = (tmp_path / "uav" / "index.csv").read_text()
    with pytest.raises(ValueError, match="not above the tallest building"):
        write_uav_dataset(tmp_path / "uav", 3, seed=1, size=(48, 64), city_size=(400, 400), altitude=(3, 6),
                          progress=False)
    assert {p.name: p.read_bytes() for p in (tmp_path / "uav" / "images").iterdir()} == before
    assert (tmp_path / "uav" / "index.csv").read_text() == index
    assert [p.name for p in (tmp_path / "uav").iterdir() if p.name.startswith(".")] == [".swapf-outputs.json"]
    # the folders it writes replace only its own: a user's images/ under --out is refused, not deleted
    mine = tmp_path / "mydata"
    (mine / "images" / "holiday").mkdir(parents=True)
    (mine / "images" / "holiday" / "IMG_0001.jpg").write_bytes(b"a photo")
    with pytest.raises(FormatError, match=r"mydata/images: a folder this command writes, but not one an earlier swapf"):
        write_uav_dataset(mine, 2, seed=1, size=(48, 64), city_size=(400, 400), progress=False)
    assert (mine / "images" / "holiday" / "IMG_0001.jpg").read_bytes() == b"a photo"
    assert sorted(p.name for p in mine.iterdir()) == ["images"]


@pytest.mark.parametrize("sub, own", [([], "{city,flight,dataset,dubai,contact}"), (["city"], "--no-rgb"),
                                       (["flight"], "--telemetry-noise"), (["dataset"], "--per-city"),
                                       (["dubai"], "--mask"), (["contact"], "--flight")])
def test_cli_help(sub, own):
    """Each help names its command and shows an option of its own (not only argparse's -h)."""
    r = subprocess.run([sys.executable, "-m", "pipelines.cli", "synth", *sub, "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert " ".join(["swapf", "synth", *sub]) in r.stdout and own in r.stdout


def test_help_shows_defaults_in_the_syntax_the_options_take(capsys):
    from pipelines.cli import main

    with pytest.raises(SystemExit):
        main(["synth", "flight", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "default 2000x1500)" in out and "(default 4-12)" in out and "(default: 200)" in out
    assert "(" + "2000, 1500)" not in out  # not a Python tuple
    with pytest.raises(SystemExit):
        main(["localize", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "same trajectory (default: 0)" in out  # a default of 0 is shown too
    assert "--quiet, --no-progress no progress bar" in out  # a flag says no "(default: False)"
    with pytest.raises(SystemExit) as e:
        main(["synth", "flight", "--dubai-heights", "4.5-7", "--out", "x"])
    assert e.value.code == 2 and "whole metres" in capsys.readouterr().err


def test_cli_dubai_and_city(tmp_path):
    from pipelines.cli import main

    assert main(["synth", "dubai", "--water", "ignore", "--out", str(tmp_path / "d")]) == 0
    assert read_map(tmp_path / "d" / "map.png").labels.shape == (1479, 2149)
    # an image alone would be paired with the vendored tile's mask
    assert main(["synth", "dubai", "--image", str(TILE8_IMAGE), "--out", str(tmp_path / "d2")]) == 2
    assert not (tmp_path / "d2").exists()
    assert main(["synth", "city", "--size", "300x200", "--seed", "3", "--out", str(tmp_path / "c")]) == 0
    assert read_map(tmp_path / "c" / "map.png").labels.shape == (200, 300)
    assert (tmp_path / "c" / "map_rgb.png").is_file()
    # rewritten without RGB: the earlier city's RGB map does not stay beside the new map
    assert main(["synth", "city", "--size", "120x80", "--seed", "1", "--no-rgb", "--out", str(tmp_path / "c")]) == 0
    assert not (tmp_path / "c" / "map_rgb.png").exists()


def test_synth_input_errors_name_the_option(tmp_path, capsys):
    from pipelines.cli import main as cli_main
    from pipelines.synth import write_uav_dataset

    assert cli_main(["synth", "flight", "--map", str(tmp_path / "ciyt"), "--out", str(tmp_path / "f"), "--frames", "2"]) == 2
    assert "ciyt: not found; expected 'city' (a synthetic city), 'dubai'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["synth", "flight", "--out", str(tmp_path / "f"), "--frames", "1"])
    assert "an integer >= 2 (a flight has at least one step)" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert cli_main(["synth", "flight", "--out", str(tmp_path / "file"), "--frames", "2"]) == 2
    assert "--out is a file, expected a folder" in capsys.readouterr().err
    assert cli_main(["synth", "city", "--size", "60x40", "--no-rgb", "--out", str(tmp_path / "c")]) == 0
    from localize.formats import write_png

    write_png(tmp_path / "small.png", np.zeros((10, 10, 3), np.uint8))
    assert cli_main(["synth", "flight", "--map", str(tmp_path / "c" / "map.png"), "--rgb-map", str(tmp_path / "small.png"),
                     "--out", str(tmp_path / "f2"), "--frames", "2"]) == 2
    err = capsys.readouterr().err
    assert "--rgb-map" in err and "small.png: 10x10 px, expected the map's size 60x40" in err
    assert not (tmp_path / "f2").exists()  # refused before anything was written
    assert cli_main(["synth", "flight", "--heights", str(tmp_path / "small.png"), "--out", str(tmp_path / "f3"),
                     "--frames", "2"]) == 2
    assert "--heights" in capsys.readouterr().err and not (tmp_path / "f3").exists()
    with pytest.raises(ValueError, match=r"--city-size 400x400 px \(400x400 m at 1 m/px\) is too small .* expected a city of at least \d+x\d+ m"):
        write_uav_dataset(tmp_path / "u", 1, seed=0, size=(32, 32), city_size=(400, 400), altitude=(380, 390), progress=False)


def test_missing_vendored_tile_names_the_files_and_the_way_out(tmp_path, monkeypatch):
    """In a built package data/dubai/ is absent: the converter says which file and what to do."""
    import pipelines.synth.dubai as dubai
    from pipelines.cli import main

    monkeypatch.setattr(dubai, "TILE8_MASK", tmp_path / "tile8_part3_mask.png")
    with pytest.raises(FileNotFoundError, match=r"tile8_part3_mask\.png missing in .*pip install -e"):
        dubai.load_dubai_tile8()
    assert main(["synth", "dubai", "--out", str(tmp_path / "m")]) == 2  # the CLI's one-line error, no traceback
    assert not (tmp_path / "m").exists()
    # a tile of the user's own needs no vendored file
    assert main(["synth", "dubai", "--image", str(TILE8_IMAGE), "--mask", str(TILE8_MASK), "--out", str(tmp_path / "m")]) == 0
    assert (tmp_path / "m" / "map.png").is_file()


def test_cities_and_flights_take_a_generator_as_their_seed():
    """Every stochastic function takes a seed or a numpy Generator: the same Generator state, the same
    city and flight; another state, another one; a fresh Generator of a seed gives what the seed gives."""
    a = make_city(200, 240, seed=np.random.default_rng(5), rgb=False)
    b = make_city(200, 240, seed=np.random.default_rng(5), rgb=False)
    assert np.array_equal(a.map.labels, b.map.labels) and a.seed is None
    assert np.array_equal(a.map.labels, make_city(200, 240, seed=5, rgb=False).map.labels)
    assert not np.array_equal(a.map.labels, make_city(200, 240, seed=np.random.default_rng(6), rgb=False).map.labels)
    m = make_city(600, 600, seed=1, rgb=False).map
    g1, t1 = make_flight(m, 5, seed=np.random.default_rng(7), altitude=100.0)
    g2, t2 = make_flight(m, 5, seed=np.random.default_rng(7), altitude=100.0)
    assert np.array_equal(g1.poses, g2.poses) and np.array_equal(t1.vx, t2.vx)
    g3, t3 = make_flight(m, 5, seed=7, altitude=100.0)  # its two streams: the Generator's spawned children
    assert np.array_equal(g1.poses, g3.poses) and np.array_equal(t1.vx, t3.vx)
    g4, t4 = make_flight(m, 5, seed=np.random.default_rng(8), altitude=100.0)
    assert not np.array_equal(g1.poses, g4.poses) and not np.array_equal(t1.vx, t4.vx)


def test_a_video_cut_short_by_a_full_disk_is_an_error_not_a_file(tmp_path):
    """OpenCV's writer reports no write error: under a file-size limit (a full disk) it left a truncated,
    unplayable video in place and the command said it succeeded."""
    import resource
    import subprocess
    import sys

    script = (
        "import numpy as np, sys\n"
        "from pathlib import Path\n"
        "from pipelines.video import VideoFileWriter\n"
        "v = VideoFileWriter(Path(sys.argv[1]), (128, 128), 10.0)\n"
        "rng = np.random.default_rng(0)\n"
        "for _ in range(60): v.write(rng.integers(0, 256, (128, 128, 3), dtype=np.uint8))\n"
        "try:\n"
        "    v.close(True)\n"
        "except OSError as e:\n"
        "    print(e); sys.exit(3)\n")

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))  # 100 kB: noise frames need ~2 MB

    out = tmp_path / "video.mp4"
    r = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, preexec_fn=limit,
                       timeout=120)
    assert r.returncode == 3, (r.stdout, r.stderr)
    assert "video.mp4: the video did not write whole" in r.stdout and "full disk" in r.stdout
    assert not out.exists() and not list(tmp_path.iterdir())
    r = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and out.is_file()  # without the limit: written and renamed into place


def test_an_odd_video_size_is_refused_or_padded_never_cropped(tmp_path):
    """OpenCV's mp4v writer cropped a 97 x 61 video to 96 x 60 without a word: the flight video was then off
    its label frames' grid. A flight video of an odd size is an error; an overlay (a picture) is padded."""
    import cv2

    from pipelines.video import VideoFileWriter

    with pytest.raises(ValueError, match=r"v.mp4: a 97 x 61 video: mp4v needs an even width and height"):
        VideoFileWriter(tmp_path / "v.mp4", (97, 61), 10.0)
    v = VideoFileWriter(tmp_path / "o.mp4", (97, 61), 10.0, pad_odd=True)
    frame = np.zeros((61, 97, 3), np.uint8)
    frame[:, -1] = 255  # the last column: kept (and copied into the padding), not cropped
    for _ in range(3):
        v.write(frame)
    v.close(True)
    cap = cv2.VideoCapture(str(tmp_path / "o.mp4"))
    ok, back = cap.read()
    cap.release()
    assert ok and back.shape == (62, 98, 3) and back[:61, 96].mean() > 200
