"""Command-line numbers: a bad value is a usage error naming the option (exit 2), not a traceback."""

import pytest

from pipelines.cli import main


@pytest.mark.parametrize("argv, option, expected", [
    (["segment-video", "--checkpoint", "c", "--video", "v.mp4", "--out", "o", "--threads", "-1"], "--threads", "a positive integer"),
    (["segment-video", "--checkpoint", "c", "--video", "v.mp4", "--out", "o", "--batch", "0"], "--batch", "a positive integer"),
    (["segment-map", "--checkpoint", "c", "--image", "i.png", "--out", "m.png", "--batch", "0"], "--batch", "a positive integer"),
    (["segment-map", "--checkpoint", "c", "--image", "i.png", "--out", "m.png", "--mpp", "-2"], "--mpp", "a number > 0"),
    (["segment-map", "--checkpoint", "c", "--image", "i.png", "--out", "m.png", "--crop", "x"], "--crop", "an integer"),
    (["localize", "--map", "m", "--labels", "l", "--telemetry", "t", "--camera", "c", "--out", "o", "--seed", "-1"],
     "--seed", "an integer >= 0"),
    (["auv-sim", "--runs", "0"], "--runs", "a positive integer"),
    (["train", "--config", "c.yaml", "--threads", "0"], "--threads", "a positive integer"),
    (["synth", "flight", "--fps", "0", "--out", "o"], "--fps", "a number > 0"),
    (["synth", "flight", "--hfov", "190", "--out", "o"], "--hfov", "a number in (0, 180)"),
    (["synth", "flight", "--width", "0", "--out", "o"], "--width", "a positive integer"),
    (["synth", "flight", "--speed", "-1", "--out", "o"], "--speed", "a number >= 0"),
    (["synth", "flight", "--map-change", "1.5", "--out", "o"], "--map-change", "a number in [0, 1]"),
    (["synth", "dataset", "uav", "--per-city", "0", "--out", "o"], "--per-city", "a positive integer"),
    # checked before a first demo run trains its segmenters (minutes), not after
    (["demo", "--frames", "1"], "--frames", "an integer >= 2"),
    (["demo", "--seed", "-1"], "--seed", "an integer >= 0"),
    # an empty output path is the current folder: refused, not written into unasked
    (["localize", "--map", "m", "--labels", "l", "--telemetry", "t", "--camera", "c", "--out", ""], "--out", "an empty path"),
    (["segment-video", "--checkpoint", "c", "--video", "v.mp4", "--out", " "], "--out", "an empty path"),
    (["segment-map", "--checkpoint", "c", "--image", "i.png", "--out", ""], "--out", "an empty path"),
    (["auv-sim", "--out", ""], "--out", "an empty path"),
    (["evaluate", "--checkpoint", "c", "--data", "d", "--out", ""], "--out", "an empty path"),
    (["export-onnx", "--checkpoint", "c", "--out", ""], "--out", "an empty path"),
    (["synth", "city", "--out", ""], "--out", "an empty path"),
])
def test_bad_numbers_are_usage_errors_naming_the_option(argv, option, expected, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and expected in err, err


def test_output_paths_in_the_way_are_clear_errors(tmp_path, capsys):
    """A file where the output folder should be, a folder where the output file should be: exit 2 with
    the path and the option, before any work (was: raw [Errno 17] / [Errno 21] messages)."""
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir.png").mkdir()
    cases = [
        (["auv-sim", "--runs", "1", "--out", str(tmp_path / "afile")], "afile: --out is a file, expected a folder"),
        (["synth", "contact", "--flight", str(tmp_path), "--out", str(tmp_path / "c.jpg")], "expected a .png file"),
    ]
    for argv, msg in cases:
        capsys.readouterr()
        assert main(argv) == 2
        assert msg in capsys.readouterr().err


def test_atomic_writes_name_a_path_in_the_way(tmp_path):
    from localize.formats import FormatError, atomic_write_text, read_camera

    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    with pytest.raises(FormatError, match=r"afile: the folder of c.png is a file, expected a folder"):
        atomic_write_text(tmp_path / "afile" / "c.png", "x")
    with pytest.raises(FormatError, match=r"adir: is a folder, expected the path of a file to write"):
        atomic_write_text(tmp_path / "adir", "x")
    with pytest.raises(FormatError, match=r"adir: camera file is a folder, expected a file"):
        read_camera(tmp_path / "adir")


def test_ctrl_c_is_one_line_and_exit_code_130(monkeypatch, capsys):
    import localize.auv.cli as auv_cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(auv_cli, "main", interrupted)
    assert main(["auv-sim", "--runs", "1", "--out", "o"]) == 130
    assert capsys.readouterr().err.strip() == "swapf auv-sim: interrupted"


def test_negative_values_join_their_option_and_the_rest_after_a_double_dash_stays():
    """``--opt -1,2`` is ``--opt=-1,2`` for a one-value option (also abbreviated), but not after ``--``, and
    not for a flag."""
    import argparse

    from pipelines.cli import join_negative_values

    p = argparse.ArgumentParser()
    p.add_argument("--start-lonlat")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("rest", nargs="*")
    argv = ["--start-lon", "-122.4,37.8", "--quiet", "-5", "--", "--start-lonlat", "-1,2"]
    assert join_negative_values(p, argv) == ["--start-lon=-122.4,37.8", "--quiet", "-5", "--", "--start-lonlat", "-1,2"]
