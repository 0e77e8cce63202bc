"""What the command line tells its user: the same spellings across commands, paths read from where they
were typed, a checkpoint given by its weights file, warnings for a field of view in radians, and errors
that name the option or config key the user set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from localize.taxonomy import UAV_CLASSES
from pipelines.cli import main
from pipelines.testing import tiny_checkpoint


@pytest.fixture(scope="module")
def small_flight(tmp_path_factory):
    """A 4-frame 32 x 32 flight over a small synthetic city (no video), and a tiny UAV checkpoint."""
    from pipelines.testing import city_flight

    d = city_flight(tmp_path_factory.mktemp("flight"), 240, 4, 32, altitude=60.0, speed=5.0, city_seed=2, video=False)
    return d, tiny_checkpoint(d / "ck", UAV_CLASSES, "segformer")


def test_localize_warns_of_a_field_of_view_in_radians(small_flight, tmp_path, capsys):
    """hfov_deg 1.0472 (60 deg written in radians) made every footprint ~57x too small, silently."""
    d, _ = small_flight
    cam = tmp_path / "camera.yaml"
    cam.write_text(yaml.safe_dump({"width": 32, "height": 32, "hfov_deg": 1.0472}))
    argv = ["localize", "--map", str(d / "map.png"), "--labels", str(d / "labels"), "--telemetry",
            str(d / "telemetry.csv"), "--camera", str(cam), "--out", str(tmp_path / "o"), "--no-plots", "--no-progress",
            "--set", "filter.n_particles=200"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"warning: {cam}: hfov_deg 1.0472 is a very narrow field of view" in err and "write 60 (degrees)" in err
    argv[argv.index(str(cam))] = str(d / "camera.yaml")  # 60 degrees: no warning
    assert main(argv) == 0
    assert "narrow field of view" not in capsys.readouterr().err


def test_synth_warns_of_a_field_of_view_in_radians(tmp_path, capsys):
    assert main(["synth", "flight", "--hfov", "1.0", "--frames", "2", "--size", "300x300", "--width", "16",
                 "--height", "16", "--altitude", "20", "--no-video", "--no-contact", "--no-rgb",
                 "--out", str(tmp_path / "f")]) == 0
    assert "--hfov: hfov_deg 1 is a very narrow field of view" in capsys.readouterr().err


def test_overrides_and_the_progress_switch_are_spelled_alike_in_every_command():
    """localize / auv-sim / evaluate take --set KEY=VALUE; train / run / demo took only positional ones
    (--set was 'unrecognized'); localize's progress switch was only --quiet."""
    import argparse
    import importlib

    from pipelines.cli import COMMANDS

    for name in ("train", "run", "demo", "localize", "auv-sim", "evaluate"):
        mod = importlib.import_module(COMMANDS[name][0])
        p = argparse.ArgumentParser()
        mod.add_arguments(p)
        need = {"train": ["--config", "c.yaml"], "run": ["--config", "c.yaml"], "demo": [], "auv-sim": ["--out", "o"],
                "localize": ["--map", "m", "--labels", "l", "--telemetry", "t", "--camera", "c", "--out", "o"],
                "evaluate": ["--checkpoint", "c", "--data", "d"]}[name]
        args = p.parse_intermixed_args([*need, "--set", "a.b=1", "--set", "c=2", "--no-progress"])
        got = getattr(args, "set_overrides", None) or args.overrides
        assert got == ["a.b=1", "c=2"], name
        assert getattr(args, "no_progress", getattr(args, "quiet", None)) is True, name


def test_train_applies_positional_and_set_overrides_alike(tmp_path, monkeypatch):
    seen = {}

    def fake_load(path, overrides):
        seen["overrides"] = list(overrides)
        raise ValueError("stop here")

    monkeypatch.setattr("seg.config.load_seg_config", fake_load)
    assert main(["train", "--config", "c.yaml", "seed=3", "--set", "run=x", "--threads", "1"]) == 2
    assert seen["overrides"] == ["seed=3", "run=x", "trainer.num_threads=1"]


def test_demo_reads_the_paths_a_user_typed_from_the_folder_they_typed_them_in(tmp_path):
    """The demo works in the project root; `cd elsewhere && swapf demo inputs.gt=gt.csv` looked for
    ROOT/gt.csv and said the current folder was the root."""
    from localize.schema import parse_override
    from pipelines.demo import user_paths_absolute

    given = ["inputs.gt=gt.csv", "out_dir=runs/x", "inputs.satellite_mpp=2", "seed=3", "inputs.map=null",
             "segment.checkpoint=/abs/ck", "segment.checkpoint=ck", 'inputs.video="my flight.mp4"',
             "inputs.camera='my #1/camera.yaml'"]
    got = [parse_override(o)[1] for o in user_paths_absolute(given, tmp_path)]
    assert got == [str(tmp_path / "gt.csv"), str(tmp_path / "runs/x"), 2, 3, None, "/abs/ck", str(tmp_path / "ck"),
                   str(tmp_path / "my flight.mp4"), str(tmp_path / "my #1/camera.yaml")]  # quotes read, not kept


def test_a_checkpoint_given_by_its_weights_file_stands_for_its_folder(small_flight, tmp_path):
    from localize.formats import FormatError
    from pipelines.infer import make_backend
    from seg.checkpoint import checkpoint_dir

    _, ck = small_flight
    assert checkpoint_dir(ck) == ck and checkpoint_dir(ck / "model.safetensors") == ck
    b = make_backend(ck / "model.safetensors", "torch", "cpu")
    assert b.checkpoint == ck and b.classes == tuple(UAV_CLASSES)
    with pytest.raises(FormatError, match=r"config.yaml: --checkpoint is a file, expected the checkpoint folder"):
        checkpoint_dir(ck / "config.yaml")
    with pytest.raises(FileNotFoundError, match=r"nope: --checkpoint: checkpoint folder not found"):
        checkpoint_dir(tmp_path / "nope")


def test_export_and_evaluate_take_the_weights_file_and_name_a_missing_data_folder(small_flight, tmp_path, capsys):
    _, ck = small_flight
    out = tmp_path / "m.onnx"
    assert main(["export-onnx", "--checkpoint", str(ck / "model.safetensors"), "--size", "32x32", "--out", str(out)]) == 0
    assert out.is_file()
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", str(ck / "model.safetensors"), "--data", str(tmp_path / "nodata"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'nodata'}: folder not found (--data {tmp_path / 'nodata'})" in err, err
    (tmp_path / "d" / "images").mkdir(parents=True)
    assert main(["evaluate", "--checkpoint", str(ck), "--data", str(tmp_path / "d"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"(--data {tmp_path / 'd'}, whose data.mask_dir is 'masks')" in err, err
    (tmp_path / "img.png").write_bytes(b"")  # a file given as the data folder: said so, not "not found"
    assert main(["evaluate", "--checkpoint", str(ck), "--data", str(tmp_path / "img.png"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'img.png'}: is a file, expected a folder (--data {tmp_path / 'img.png'})" in err, err


def test_backend_errors_name_the_config_keys_of_swapf_run(small_flight):
    import torch

    from pipelines.infer import make_backend, setting_names

    _, ck = small_flight
    with pytest.raises(ValueError, match=r"^segment.device 'gpu', expected auto, cpu or cuda"):
        make_backend(ck, "torch", "gpu", None, None, "x", *setting_names("segment"))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"^segment.device cuda: PyTorch sees no CUDA device here"):
            make_backend(ck, "torch", "cuda", None, None, "x", *setting_names("segment"))
        with pytest.raises(ValueError, match=r"^--device cuda: PyTorch sees no CUDA device here"):
            make_backend(ck, "torch", "cuda")


@pytest.mark.parametrize("extra, msg", [
    (["--map", "dubai", "--rgb-map", "/nonexist.png"], "--rgb-map /nonexist.png: applies to a --map PATH only"),
    (["--map", "dubai", "--size", "10x10"], "--size 10x10: applies to --map city only (--map dubai has its own size)"),
    (["--map", "dubai", "--heights", "h.png"],
     "--heights h.png: applies to a --map PATH only (--map dubai draws random heights (--dubai-heights))"),
    (["--map", "city", "--dubai-heights", "2-5"], "--dubai-heights 2-5: applies to --map dubai or a --map PATH only "
                                                  "(--map city makes its own heights)"),
])
def test_synth_flight_refuses_options_its_map_ignores(extra, msg, tmp_path, capsys):
    assert main(["synth", "flight", *extra, "--frames", "2", "--no-video", "--no-contact", "--out", str(tmp_path / "f")]) == 2
    assert msg in capsys.readouterr().err


def test_synth_flight_over_a_map_path_refuses_size_and_mpp_and_names_a_folder(small_flight, tmp_path, capsys):
    d, _ = small_flight
    for extra, msg in ((["--mpp", "2"], "--mpp 2.0: applies to --map city or --map dubai only (--map "),
                       (["--size", "50x50"], "--size 50x50: applies to --map city only")):
        assert main(["synth", "flight", "--map", str(d / "map.png"), *extra, "--frames", "2", "--out", str(tmp_path / "f")]) == 2
        assert msg in capsys.readouterr().err
    assert main(["synth", "flight", "--map", str(d), "--frames", "2", "--out", str(tmp_path / "f")]) == 2
    assert f"--map {d}: is a folder; expected" in capsys.readouterr().err


def test_synth_flight_over_a_map_path_says_what_it_cannot_render(small_flight, tmp_path, capsys):
    """A map class the renderer does not know renders as unknown (255), and a map without --rgb-map gives
    label frames only: both said."""
    from localize.formats import read_map, write_map

    d, _ = small_flight
    m = read_map(d / "map.png")
    m.classes = ("bldg",) + tuple(m.classes[1:])
    write_map(tmp_path / "odd.png", m)
    assert main(["synth", "flight", "--map", str(tmp_path / "odd.png"), "--frames", "2", "--no-contact",
                 "--altitude", "40", "--out", str(tmp_path / "f")]) == 0
    err = capsys.readouterr().err
    assert "class(es) ['bldg'] are none of the names the renderer knows" in err
    assert "without --rgb-map: no RGB frames" in err


@pytest.mark.parametrize("argv, msg", [
    (["uav", "--water", "keep"], "--water keep: applies to 'dataset sat' only, not to 'dataset uav'"),
    (["sat", "--altitude", "100-200"], "--altitude 100-200: applies to 'dataset uav' only, not to 'dataset sat'"),
    (["sat", "--hfov", "50"], "--hfov 50.0: applies to 'dataset uav' only"),
])
def test_synth_dataset_refuses_options_the_other_kind_takes(argv, msg, tmp_path, capsys):
    """An option the dataset kind would ignore is refused (as synth flight does), not silently dropped."""
    assert main(["synth", "dataset", *argv, "--n", "1", "--out", str(tmp_path / "d")]) == 2
    assert msg in capsys.readouterr().err and not (tmp_path / "d").exists()


def test_synth_altitude_zero_and_a_city_smaller_than_its_tiles_are_usage_errors(tmp_path, capsys):
    for argv in (["synth", "flight", "--altitude", "0", "--out", str(tmp_path / "f")],
                 ["synth", "dataset", "uav", "--altitude", "0-100", "--out", str(tmp_path / "u")]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and "expected an altitude > 0 m" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a range the wrong way round: the same bound stated
        main(["synth", "flight", "--altitude", "500-150", "--out", str(tmp_path / "f")])
    assert "expected a number or LO-HI with 0 < LO <= HI" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()
    assert main(["synth", "dataset", "sat", "--size", "64x64", "--city-size", "32x32", "--n", "1",
                 "--out", str(tmp_path / "s")]) == 2
    assert "--city-size 32x32: smaller than a tile (--size 64x64)" in capsys.readouterr().err


def test_segment_map_names_a_folder_given_as_the_image(small_flight, tmp_path, capsys):
    d, _ = small_flight
    sat = tiny_checkpoint(tmp_path / "ck", ["building", "ground", "road", "vegetation"], "unet")
    assert main(["segment-map", "--checkpoint", str(sat), "--image", str(d), "--out", str(tmp_path / "m.png")]) == 2
    assert f"{d}: image file is a folder, expected a file" in capsys.readouterr().err


def test_localize_checks_the_confusion_file_before_any_work(small_flight, tmp_path, capsys):
    d, _ = small_flight
    base = ["localize", "--map", str(d / "map.png"), "--labels", str(d / "labels"), "--telemetry",
            str(d / "telemetry.csv"), "--camera", str(d / "camera.yaml"), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main([*base, "--confusion", str(tmp_path / "none.csv")]) == 2
    assert f"{tmp_path / 'none.csv'}: --confusion: confusion matrix CSV not found" in capsys.readouterr().err
    # a CSV of many rows that is not a confusion matrix: its rows are not all printed
    bad = tmp_path / "gt_like.csv"
    bad.write_text("frame,x,y\n" + "".join(f"{i},1,2\n" for i in range(150)))
    assert main([*base, "--confusion", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "... (150 rows)" in err and "'149'" not in err
    assert not (tmp_path / "o" / "poses.csv").exists()


def test_version_and_help_without_restructuredtext(capsys):
    from pipelines.cli import plain_text

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    import re

    version = re.search(r'^version = "([^"]+)"', (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(), re.M)
    assert capsys.readouterr().out.strip() == f"swapf {version.group(1)}"
    assert plain_text("see :mod:`pipelines.stages` and ``segment.json``.\n\nExamples::\n") == \
        "see pipelines.stages and segment.json.\n\nExamples:\n"
    for cmd in ("run", "segment-video", "train"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        out = capsys.readouterr().out
        assert "``" not in out and ":mod:" not in out and not re.search(r"::$", out, re.M), cmd


def test_a_swapf_warning_prints_as_one_line_through_the_cli(small_flight, tmp_path):
    d, _ = small_flight
    argv = ["localize", "--map", str(d / "map.png"), "--labels", str(d / "labels"), "--telemetry",
            str(d / "telemetry.csv"), "--camera", str(d / "camera.yaml"), "--out", str(tmp_path / "o"), "--no-plots",
            "--no-progress", "--set", "filter.n_particles=200", "--set", "use_telemetry_alt=false",
            "--set", "search.enabled=true"]
    import subprocess
    import sys

    # a process of its own: pytest records warnings in-process instead of printing them
    run = subprocess.run([sys.executable, "-c", "import sys; from pipelines.cli import main; sys.exit(main(sys.argv[1:]))",
                          *argv], capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent)
    assert run.returncode == 0, run.stderr
    err = run.stderr
    assert "warning: search.enabled: the track search needs a measured altitude" in err
    assert "UserWarning" not in err and "localizer.py" not in err  # no source path, no category


def test_swapf_warnings_print_as_one_line_and_others_keep_their_source():
    """swapf's own warnings read as its other messages (``warning: ...``); another package's keep Python's
    format, which names where they come from."""
    import warnings
    from pathlib import Path

    import localize.formats
    from pipelines.cli import _format_warning

    ours = _format_warning("map.yaml: crs not checked", UserWarning, localize.formats.__file__, 312, "warnings.warn(...)")
    assert ours == "warning: map.yaml: crs not checked\n"
    other = _format_warning("deprecated", DeprecationWarning, warnings.__file__, 7, None)
    assert other.startswith(str(Path(warnings.__file__))) and "DeprecationWarning: deprecated" in other
    numpy_in_ours = _format_warning("invalid value encountered in divide", RuntimeWarning, localize.formats.__file__, 9)
    assert "RuntimeWarning: invalid value" in numpy_in_ours  # not swapf's own message: where it came from stays
    from pipelines.cli import main

    before = warnings.formatwarning
    with pytest.raises(SystemExit):
        main(["--version"])
    assert warnings.formatwarning is before  # main() installs it only while it runs, whatever way it ends


def test_cli_review_findings(tmp_path, capsys, monkeypatch):
    """A still image given as the video ran as a one-frame flight (exit 0); a window of 1 px made
    segment-map run for ever; synth contact named a made-up path; a size beyond the machine's memory was
    a traceback."""
    import numpy as np

    from localize.formats import write_png

    img = tmp_path / "frame.png"
    write_png(img, np.zeros((8, 8, 3), np.uint8))
    from pipelines.video import probe_video

    with pytest.raises(Exception, match=r"frame.png: a still image, expected a video"):
        probe_video(img)
    import shutil

    shutil.copy(img, tmp_path / "flight.mp4")  # by its content too, whatever its name says
    with pytest.raises(Exception, match=r"flight.mp4: a still image \(PNG\), expected a video"):
        probe_video(tmp_path / "flight.mp4")
    with pytest.raises(SystemExit):
        main(["segment-map", "--checkpoint", "c", "--image", str(img), "--out", str(tmp_path / "m.png"), "--crop", "1"])
    assert "an integer >= 32" in capsys.readouterr().err
    assert main(["synth", "contact", "--flight", str(img), "--out", str(tmp_path / "cs.png")]) == 2
    assert f"--flight {img}: is a file; expected a flight folder" in capsys.readouterr().err
    import pipelines.synth.city as city

    def too_big(*a, **k):  # numpy's allocation error for a 1,000,000 x 1,000,000 city (not allocated here)
        raise MemoryError("Unable to allocate 931. GiB for an array with shape (1000000, 1000000)")

    monkeypatch.setattr(city, "make_city", too_big)
    assert main(["synth", "city", "--size", "1000000x1000000", "--out", str(tmp_path / "c")]) == 2
    assert "not enough memory (Unable to allocate 931. GiB" in capsys.readouterr().err


def test_a_path_the_console_cannot_encode_is_printed_escaped_not_an_error(tmp_path, monkeypatch):
    """stdout in cp1252 (Windows) or ASCII (a C locale, a pipe): the final line naming an output folder
    with other characters made a finished command fail with a UnicodeEncodeError (exit 2)."""
    import io
    import sys

    from pipelines.cli import main

    raw = io.BytesIO()
    out = io.TextIOWrapper(raw, encoding="cp1252", errors="strict")
    monkeypatch.setattr(sys, "stdout", out)
    target = tmp_path / "\u5f20 city"
    assert main(["synth", "city", "--size", "64x64", "--seed", "1", "--out", str(target)]) == 0
    out.flush()
    assert (target / "map.png").is_file() and b"\\u5f20 city" in raw.getvalue()
