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
])
def test_bad_numbers_are_usage_errors_naming_the_option(argv, option, expected, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and expected in err, err
