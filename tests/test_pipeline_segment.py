"""segment-video and segment-map on tiny untrained models and tiny videos written in tmp_path."""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
import pytest

from localize.formats import FormatError, frame_name, list_label_frames, read_label_png, read_map
from localize.taxonomy import SAT_CLASSES, UAV_CLASSES
from pipelines.segment_map import sliding_window_labels, segment_map, window_starts
from pipelines.segment_video import segment_video
from pipelines.testing import mp4_index_offset, random_frames, tiny_checkpoint, write_video


@pytest.fixture(scope="module")
def uav_ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("ck"), UAV_CLASSES, "segformer")


@pytest.fixture(scope="module")
def sat_ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("cku"), SAT_CLASSES, "unet")


def _labels(folder):
    return {k: read_label_png(p) for k, p in list_label_frames(folder).items()}


def test_segment_video_writes_frames_and_resumes(uav_ckpt, tmp_path):
    video = write_video(tmp_path / "v.mp4", random_frames(10, 64, 96, seed=1))
    out = tmp_path / "labels"
    r1 = segment_video(uav_ckpt, video, out, batch=3, progress=False, limit=4)  # interrupted after 4 frames
    assert r1.written == 4 and not r1.complete
    assert sorted(list_label_frames(out)) == [0, 1, 2, 3]
    first = {k: p.stat().st_mtime_ns for k, p in list_label_frames(out).items()}
    r2 = segment_video(uav_ckpt, video, out, batch=3, progress=False, previews=True, overlay=tmp_path / "ov.mp4")
    assert r2.complete and r2.resumed == 4 and r2.written == 6
    # frames of another size than the checkpoint's training crops (64 px): another scale on the ground, said
    assert any("was trained on 64 x 64 px frames and segments 96 x 64 px ones here" in w and "--size 64x43" in w
               for w in r2.warnings), r2.warnings
    # the scale follows the width: 64 px wide is the training's, whatever the height (no squashing asked for)
    at64 = segment_video(uav_ckpt, video, tmp_path / "l64", size=(64, 48), batch=5, progress=False)
    assert at64.complete and not any("was trained on" in w for w in at64.warnings)
    # ... but 96 x 64 px frames at 64 x 48 are squashed: said, with the size that keeps their aspect
    assert any("frames are 96x64 and --size 64x48 stretches them to another aspect ratio" in w and "--size 64x43" in w
               for w in at64.warnings), at64.warnings
    kept = segment_video(uav_ckpt, video, tmp_path / "l48", size=(48, 32), progress=False)
    assert not any("aspect" in w for w in kept.warnings), kept.warnings
    # stretched and at another width than the training's: both warnings name the one size that mends both
    both = segment_video(uav_ckpt, video, tmp_path / "l128", size=(128, 128), progress=False)
    said = [w for w in both.warnings if "--size" in w]
    assert len(said) == 2 and all("--size 64x43" in w for w in said), said
    frames = list_label_frames(out)
    assert sorted(frames) == list(range(10))
    assert all(frames[k].stat().st_mtime_ns == t for k, t in first.items())  # finished frames not redone
    labs = _labels(out)
    assert all(v.shape == (64, 96) and v.dtype == np.uint8 and v.max() < len(UAV_CLASSES) for v in labs.values())
    # the 4 finished frames get their previews from their label PNGs (not redone: mtimes above)
    assert len(list((out / "preview").glob("[0-9]*.png"))) == 10
    # and the key to their colours: every class of the checkpoint, in its colour
    from localize.formats import read_image_rgb
    from localize.taxonomy import palette

    key = read_image_rgb(out / "preview" / "legend.png")
    assert {tuple(palette(UAV_CLASSES)[i]) for i in range(len(UAV_CLASSES))} <= {tuple(c) for c in key.reshape(-1, 3)}
    import cv2

    from localize.taxonomy import colorize

    assert np.array_equal(cv2.imread(str(out / "preview" / frame_name(2)))[..., ::-1], colorize(labs[2], UAV_CLASSES))
    # the overlay (written by the writer thread, resumed frames included) has every frame, in order
    from pipelines.video import VideoStream

    rgb = [im for _, im in VideoStream(video).frames()]
    ov = [im for _, im in VideoStream(tmp_path / "ov.mp4").frames()]
    want = [(0.5 * rgb[k] + 0.5 * colorize(labs[k], UAV_CLASSES)).astype(np.float32) for k in range(10)]
    assert len(ov) == 10
    for k, im in enumerate(ov):
        err = [np.abs(im.astype(np.float32) - w).mean() for w in want]
        assert int(np.argmin(err)) == k
    assert not list(out.glob(".*tmp")) and not list(tmp_path.glob(".*tmp*"))  # nothing half-written left
    meta = json.loads((out / "segment.json").read_text())
    assert meta["complete"] and meta["frames"] == list(range(10)) and meta["classes"] == list(UAV_CLASSES)
    # a fresh uninterrupted run gives the same labels
    r3 = segment_video(uav_ckpt, video, tmp_path / "ref", batch=4, progress=False)
    ref = _labels(tmp_path / "ref")
    assert r3.written == 10 and all(np.array_equal(ref[k], labs[k]) for k in ref)
    # frames cut short on disk (a crash before the data reached it: empty, or half a file) are made again
    (out / frame_name(3)).write_bytes(b"")
    data = (out / frame_name(5)).read_bytes()
    (out / frame_name(5)).write_bytes(data[: len(data) // 2])
    r4 = segment_video(uav_ckpt, video, out, batch=3, progress=False)
    assert r4.written == 2 and r4.resumed == 8 and r4.complete
    assert all(np.array_equal(v, labs[k]) for k, v in _labels(out).items())


def test_an_interrupted_segment_video_resumes_to_the_same_labels(uav_ckpt, tmp_path, monkeypatch):
    """Ctrl-C in the middle of a run: the frames already segmented are on disk, segment.json says the run
    is incomplete, nothing half-written is left; a killed writer's temp file is cleaned up on resume; the
    resumed run ends with the labels of an uninterrupted one."""
    from pipelines import infer

    video = write_video(tmp_path / "v.mp4", random_frames(9, 64, 64, seed=7))
    out = tmp_path / "labels"
    real = infer.make_backend
    calls = {"n": 0}

    def interrupting(*a, **k):
        eng = real(*a, **k)
        predict = eng.predict

        def predict_then_interrupt(x):
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt
            return predict(x)
        eng.predict = predict_then_interrupt
        return eng

    monkeypatch.setattr(infer, "make_backend", interrupting)
    with pytest.raises(KeyboardInterrupt):
        segment_video(uav_ckpt, video, out, batch=2, progress=False, previews=True)
    monkeypatch.setattr(infer, "make_backend", real)
    assert sorted(list_label_frames(out)) == [0, 1, 2, 3]  # the two batches before the interrupt
    assert not json.loads((out / "segment.json").read_text())["complete"]
    assert not list(out.glob(".*tmp")) and not list((out / "preview").glob(".*tmp"))
    (out / ".000004.png.k1ll3d.tmp").write_bytes(b"\x89PNG half")  # as a writer killed with SIGKILL leaves it
    (out / "preview" / frame_name(1)).unlink()  # as a run killed between a label PNG and its preview leaves it
    r = segment_video(uav_ckpt, video, out, batch=2, progress=False, previews=True)
    assert r.complete and r.resumed == 4 and r.written == 5
    assert not list(out.glob(".*tmp"))
    assert json.loads((out / "segment.json").read_text())["complete"]
    ref = segment_video(uav_ckpt, video, tmp_path / "ref", batch=2, progress=False)
    assert ref.written == 9
    got, want = _labels(out), _labels(tmp_path / "ref")
    assert sorted(got) == list(range(9)) and all(np.array_equal(got[k], want[k]) for k in want)
    assert len(list((out / "preview").glob("[0-9]*.png"))) == 9


def test_an_overlay_that_is_the_video_or_not_mp4_is_refused_before_anything_is_written(uav_ckpt, tmp_path):
    video = write_video(tmp_path / "v.mp4", random_frames(3, 64, 64, seed=1))
    before = video.read_bytes()
    with pytest.raises(FormatError, match=r"--overlay is the input video itself"):
        segment_video(uav_ckpt, video, tmp_path / "o1", progress=False, overlay=video)
    assert video.read_bytes() == before
    with pytest.raises(FormatError, match=r"ov\.txt: --overlay must end in \.mp4"):
        segment_video(uav_ckpt, video, tmp_path / "o2", progress=False, overlay=tmp_path / "ov.txt")
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()  # no segment.json to block a rerun


def test_segment_map_refuses_to_overwrite_its_input_image(sat_ckpt, tmp_path):
    from localize.formats import write_png

    img = tmp_path / "sat.png"
    write_png(img, np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    before = img.read_bytes()
    with pytest.raises(FormatError, match=r"would overwrite the input image"):
        segment_map(sat_ckpt, img, img, crop=64, stride=64, progress=False)
    assert img.read_bytes() == before
    # the CLI's default stride follows --crop (3/4 of it): --crop alone is enough
    from pipelines.cli import main as cli_main

    assert cli_main(["segment-map", "--checkpoint", str(sat_ckpt), "--image", str(img), "--out", str(tmp_path / "m.png"),
                     "--crop", "32", "--no-progress"]) == 0
    assert read_map(tmp_path / "m.png").labels.shape == (64, 64)


def test_segment_map_refuses_a_truncated_or_empty_image(sat_ckpt, tmp_path):
    """A JPEG cut short was segmented with OpenCV's grey fill, into a finished map (review finding)."""
    import cv2

    ok, enc = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (96, 96, 3), dtype=np.uint8))
    (tmp_path / "cut.jpg").write_bytes(enc.tobytes()[: len(enc) // 4])
    with pytest.raises(FormatError, match=r"cut\.jpg: truncated JPEG"):
        segment_map(sat_ckpt, tmp_path / "cut.jpg", tmp_path / "m.png", crop=64, stride=64, progress=False)
    with pytest.raises(ValueError, match=r"crop 64 and stride 96: expected 1 <= stride <= crop"):  # before the image
        segment_map(sat_ckpt, tmp_path / "missing.png", tmp_path / "m.png", crop=64, stride=96, progress=False)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(FormatError, match=r"empty\.png: empty file"):
        segment_map(sat_ckpt, tmp_path / "empty.png", tmp_path / "m.png", crop=64, stride=64, progress=False)
    assert not (tmp_path / "m.png").exists()


def test_segment_video_stride_size_and_settings_guard(uav_ckpt, tmp_path):
    video = write_video(tmp_path / "v.mp4", random_frames(7, 64, 64, seed=2))
    out = tmp_path / "labels"
    r = segment_video(uav_ckpt, video, out, stride=3, size=(32, 48), progress=False)
    assert r.frames == [0, 3, 6] and r.last_frame == 6
    assert read_label_png(out / "000003.png").shape == (48, 32)
    r = segment_video(uav_ckpt, video, tmp_path / "every4", stride=4, progress=False)
    assert r.frames == [0, 4] and r.last_frame == 6  # frames 5 and 6 were read, not segmented
    with pytest.raises(ValueError, match=r"segment\.json: field 'size' is .* but this run has"):
        segment_video(uav_ckpt, video, out, stride=3, size=(64, 64), progress=False)
    # resuming with the other backend would record it for frames the first one made
    with pytest.raises(ValueError, match=r"segment\.json: field 'backend' is 'torch' but this run has 'onnx'"):
        segment_video(uav_ckpt, video, out, stride=3, size=(32, 48), backend="onnx", progress=False)


def test_torch_and_onnx_backends_agree(uav_ckpt, tmp_path):
    shutil.copytree(uav_ckpt, tmp_path / "ck")  # its ONNX cache stays out of the shared checkpoint
    uav_ckpt = tmp_path / "ck"
    video = write_video(tmp_path / "v.mp4", random_frames(6, 64, 64, seed=3))
    segment_video(uav_ckpt, video, tmp_path / "t", backend="torch", device="cpu", progress=False)
    r = segment_video(uav_ckpt, video, tmp_path / "o", backend="onnx", device="cpu", progress=False)
    assert r.backend == "onnx"
    a, b = _labels(tmp_path / "t"), _labels(tmp_path / "o")
    agree = np.mean([np.mean(a[k] == b[k]) for k in a])
    assert sorted(a) == sorted(b) == list(range(6)) and agree > 0.99
    # the graph's one-time export is part of the run's time but not of its frames/s
    assert 0 < r.setup_seconds < r.seconds and r.fps == pytest.approx(r.written / (r.seconds - r.setup_seconds))


def test_corrupt_video_reports_damaged_frames_and_processes_the_rest(uav_ckpt, tmp_path):
    video = write_video(tmp_path / "v.mp4", random_frames(30, 64, 64, seed=4))
    idx = mp4_index_offset(video)
    assert idx > 0
    data = bytearray(video.read_bytes())
    a, b = int(idx * 0.4), int(idx * 0.5)
    data[a:b] = bytes(b - a)  # corrupt a stretch in the middle, keep the mp4 index
    video.write_bytes(bytes(data))
    r = segment_video(uav_ckpt, video, tmp_path / "labels", progress=False)
    assert r.damaged, "the corrupt stretch should be reported"
    assert r.warnings and "could not be decoded" in r.warnings[0]
    assert len(r.frames) + len(r.damaged) == 30 and max(r.frames) > max(r.damaged)  # frames after it processed


def test_a_long_damaged_stretch_does_not_end_the_video(tmp_path):
    """Over 50 frames in a row that fail to decode used to end the video there ("frames 54..199 are
    missing"), although the frames after the damage decode (review finding): they are processed."""
    from pipelines.video import VideoStream

    video = write_video(tmp_path / "long.mp4", random_frames(200, 64, 64, seed=3), fps=25)
    idx = mp4_index_offset(video)
    data = bytearray(video.read_bytes())
    a, b = int(idx * 0.3), int(idx * 0.7)
    data[a:b] = bytes(b - a)
    video.write_bytes(bytes(data))
    s = VideoStream(video)
    got = [k for k, _ in s.frames()]
    assert len(s.damaged) > 50 and got[-1] == 199 and s.missing_after is None
    assert len(got) + len(s.damaged) == 200


def _dropping_capture(n: int):
    """cv2.VideoCapture, except that the decoder drops the first ``n`` frames without an error (a damaged
    first keyframe)."""
    import cv2

    real = cv2.VideoCapture

    class Dropping:
        def __init__(self, *a):
            self.c, self.first = real(*a), True

        def grab(self):
            if self.first:
                self.first = False
                for _ in range(n):
                    self.c.grab()
            return self.c.grab()

        def __getattr__(self, name):
            return getattr(self.c, name)

    return Dropping


def test_frames_the_decoder_drops_at_the_start_keep_the_numbers_after_them(tmp_path, monkeypatch):
    """A decoder that silently drops the first frames (a damaged first keyframe): the first good frame
    was numbered 0, shifting every frame onto an earlier telemetry row, and a 'missing tail' was reported
    (review finding). Numbers follow the timestamps: 0-4 are damaged, 5-19 keep their numbers."""
    import cv2

    from pipelines.video import VideoStream

    video = write_video(tmp_path / "c.mp4", random_frames(20, 32, 32), fps=10)
    monkeypatch.setattr(cv2, "VideoCapture", _dropping_capture(5))
    s = VideoStream(video)
    assert [k for k, _ in s.frames()] == list(range(5, 20))
    assert s.damaged == [0, 1, 2, 3, 4] and s.missing_after is None


def test_a_frame_without_a_usable_timestamp_keeps_the_others_numbered_by_theirs(tmp_path, monkeypatch):
    """One unusable timestamp (OpenCV's negative one, or a corrupt packet's hours ahead) switched the rest of
    the video to numbering by count (frames after a dropped stretch then landed on other telemetry rows),
    or made a frame number of 36,015 (a 36,000-frame overlay, a false 'more frames followed')."""
    import cv2

    from pipelines import video as V

    path = write_video(tmp_path / "v.mp4", random_frames(30, 32, 32, seed=1), fps=10.0)
    real_open = V._open

    class Cap:  # timestamps of frames 0-29, skipping 10-14 (dropped by the decoder), with two bad ones
        def __init__(self, cap):
            self.cap, self.n = cap, -1

        def grab(self):
            ok = self.cap.grab()
            self.n += 1 if ok else 0
            return ok

        def get(self, prop):
            if prop != cv2.CAP_PROP_POS_MSEC:
                return self.cap.get(prop)
            f = self.n if self.n < 10 else self.n + 5  # frames 10.. carry the numbers 15..
            if self.n == 7:
                return -1.0  # no timestamp
            if self.n == 20:
                return 3.6e6  # an hour ahead
            return f * 100.0

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(V, "_open", lambda p: Cap(real_open(p)))
    s = V.VideoStream(path)
    nums = [k for k, _ in s.frames()]
    assert s.by_timestamp and max(nums) < 40
    assert 7 in nums and s.untimed == [7, 25]  # each numbered after the frame before it
    assert nums[-1] == 34  # the last frame keeps its timestamp's number: the stretch 10-14 stays dropped
    assert set(range(10, 15)) <= set(s.damaged) and s.beyond_announced == 5
    assert any("2 frame(s) had no usable timestamp" in w for w in s.problems())


def test_truncated_video_is_reported(uav_ckpt, tmp_path):
    video = write_video(tmp_path / "v.avi", random_frames(20, 64, 64, seed=5), fourcc="MJPG")
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])  # cut mid-file, as an interrupted recording
    r = segment_video(uav_ckpt, video, tmp_path / "labels", progress=False)
    assert 0 < len(r.frames) < 20 and r.missing_after == len(r.frames) == r.last_frame + 1
    # an AVI's timestamps count its frames: numbered by them, with no count-numbering caveat (it claimed one)
    assert any("truncated or corrupt" in w and "numbered by count" not in w for w in r.warnings)
    mp4 = write_video(tmp_path / "w.mp4", random_frames(5, 64, 64, seed=6))
    mp4.write_bytes(mp4.read_bytes()[: mp4_index_offset(mp4) // 2])  # mp4 cut before its index: unreadable
    with pytest.raises(FormatError, match=r"w\.mp4.*cannot open|cannot open.*w\.mp4"):
        segment_video(uav_ckpt, mp4, tmp_path / "l2", progress=False)
    (tmp_path / "x.mp4").write_bytes(b"not a video at all")
    with pytest.raises(FormatError, match=r"x\.mp4: OpenCV cannot open this video"):
        segment_video(uav_ckpt, tmp_path / "x.mp4", tmp_path / "l3", progress=False)
    # a recording stopped before its first frame: a video with no frames is an error, not an empty success
    import cv2

    w = cv2.VideoWriter(str(tmp_path / "empty.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 64))
    w.release()
    with pytest.raises(FormatError, match=r"empty\.avi: no frame could be read"):
        segment_video(uav_ckpt, tmp_path / "empty.avi", tmp_path / "l4", overlay=tmp_path / "ov4.mp4", progress=False)
    assert not list((tmp_path / "l4").glob("*.png"))
    assert not (tmp_path / "ov4.mp4").exists() and not list(tmp_path.glob(".ov4*"))  # no empty overlay published


def _frames_with_index(n: int, h: int = 64, w: int = 80) -> np.ndarray:
    """Frames that show their own index in six white bars (bit b: columns 12 b + 2 ... 12 b + 12)."""
    out = np.random.default_rng(0).integers(0, 60, (n, h, w, 3)).astype(np.uint8)
    for i in range(n):
        for b in range(6):
            if (i >> b) & 1:
                out[i, 40:56, b * 12 + 2:b * 12 + 12] = 255
    return out


def _shown_index(f: np.ndarray) -> int:
    return sum(int(f[44:52, b * 12 + 4:b * 12 + 10].mean() > 127) << b for b in range(6))


def test_a_grayscale_video_is_reported(tmp_path):
    """OpenCV decodes a grayscale video to three equal channels: segmented as if colour, without a word."""
    from pipelines.video import VideoStream

    colour = _frames_with_index(6)
    gray = np.repeat(colour[..., :1], 3, axis=3)
    s = VideoStream(write_video(tmp_path / "g.mp4", gray, fps=10))
    assert len(list(s.frames())) == 6 and s.grayscale
    assert any("the frames are grayscale (their three channels agree)" in w for w in s.problems())
    c = VideoStream(write_video(tmp_path / "c.mp4", colour, fps=10))
    assert len(list(c.frames())) == 6 and c.grayscale is False and not c.problems()
    fade = colour.copy()
    fade[:3] = 0  # a fade in from black: blank frames say nothing either way
    f = VideoStream(write_video(tmp_path / "f.mp4", fade, fps=10))
    assert len(list(f.frames())) == 6 and f.grayscale is False and not f.problems()


def test_frames_after_damage_inside_a_video_keep_their_numbers(tmp_path):
    """The decoder drops frames after corrupt bytes mid-file without an error; numbered by count, every later
    frame took an earlier frame's number (and telemetry row). Numbered by timestamp, they keep their own."""
    from pipelines.video import VideoStream

    p = write_video(tmp_path / "v.mp4", _frames_with_index(40), fps=10)
    data = bytearray(p.read_bytes())
    a, b = int(len(data) * 0.45), int(len(data) * 0.52)
    data[a:b] = np.random.default_rng(1).integers(0, 256, b - a, dtype=np.uint8).tobytes()
    p.write_bytes(bytes(data))
    s = VideoStream(p)
    got = {i: _shown_index(f) for i, f in s.frames()}
    assert s.by_timestamp and len(got) < 40 and s.damaged  # frames were lost, and said so
    after = [i for i in got if i > max(s.damaged)]
    # past the next keyframe the frames are whole again, each under its own number (28 ... 39 here)
    assert len(after) >= 10 and all(got[i] == i for i in after[-10:]), got
    assert any("could not be decoded (or the decoder dropped them" in w for w in s.problems())
    clean = VideoStream(write_video(tmp_path / "c.mp4", _frames_with_index(12), fps=10))
    assert [i for i, _ in clean.frames()] == list(range(12)) and not clean.damaged and not clean.repeated
    assert not clean.problems()
    clean.info.rotation = 90  # what a phone's rotate tag reads as (OpenCV turns the frames; the user must know)
    assert any("asks for a rotation of 90 deg; the frames are decoded rotated" in w for w in clean.problems())
    # a container whose fps field disagrees with its timestamps (here: 10 fps stamps, 30 announced) would
    # number the frames 0, 3, 6, ... and pair them with the wrong telemetry rows: counted instead, and said
    odd = VideoStream(tmp_path / "c.mp4")
    odd.info.fps = 30.0
    assert [i for i, _ in odd.frames()] == list(range(12)) and not odd.by_timestamp
    assert any("timestamps step by 3 frames at the 30 frames/s the container announces" in w for w in odd.problems())


def test_the_overlay_keeps_the_source_timing_across_damaged_frames(uav_ckpt, tmp_path):
    """Frames lost to damage were left out of the overlay video, so everything after them ran early."""
    import cv2

    p = write_video(tmp_path / "v.mp4", _frames_with_index(40), fps=10)
    data = bytearray(p.read_bytes())
    a, b = int(len(data) * 0.45), int(len(data) * 0.52)
    data[a:b] = np.random.default_rng(1).integers(0, 256, b - a, dtype=np.uint8).tobytes()
    p.write_bytes(bytes(data))
    r = segment_video(uav_ckpt, p, tmp_path / "labels", overlay=tmp_path / "ov.mp4", progress=False)
    assert r.damaged and len(r.frames) < 40
    cap = cv2.VideoCapture(str(tmp_path / "ov.mp4"))
    n = 0
    while cap.grab():
        n += 1
    assert n == r.last_frame + 1 == 40  # one overlay frame per source frame, the lost ones held


def test_the_overlay_holds_frames_lost_before_the_first(uav_ckpt, tmp_path, monkeypatch):
    """Frames lost before the first decoded one were left out: the overlay ran early (review finding)."""
    import cv2

    p = write_video(tmp_path / "v.mp4", _frames_with_index(20), fps=10)
    monkeypatch.setattr(cv2, "VideoCapture", _dropping_capture(3))
    r = segment_video(uav_ckpt, p, tmp_path / "labels", overlay=tmp_path / "ov.mp4", progress=False)
    monkeypatch.undo()
    assert r.damaged == [0, 1, 2] and r.frames[0] == 3
    cap = cv2.VideoCapture(str(tmp_path / "ov.mp4"))
    n = 0
    while cap.grab():
        n += 1
    assert n == 20


def test_checkpoint_classes_must_match(uav_ckpt, tmp_path):
    video = write_video(tmp_path / "v.mp4", random_frames(2, 32, 32))
    with pytest.raises(ValueError, match=r"classes.json.*do not match"):
        segment_video(uav_ckpt, video, tmp_path / "l", expected_classes=list(SAT_CLASSES), progress=False)


def test_window_starts_cover_the_image():
    assert window_starts(100, 100, 50) == [0]
    assert window_starts(250, 100, 75) == [0, 75, 150]
    s = window_starts(1480, 512, 384)
    assert s[0] == 0 and s[-1] == 1480 - 512 and all(b - a <= 384 for a, b in zip(s, s[1:]))


def test_sliding_window_equals_whole_image_for_a_pointwise_model():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (150, 230, 3), dtype=np.uint8)
    w = rng.normal(size=(4, 3)).astype(np.float32)

    def logits(b):  # per-pixel linear model: windows see exactly what the whole image does
        return np.einsum("cj,bhwj->bchw", w, b.astype(np.float32))

    lab, avg = sliding_window_labels(img, logits, 4, crop=64, stride=40, batch=3, return_logits=True)
    whole = logits(img[None])[0]
    np.testing.assert_allclose(avg, whole, rtol=1e-5, atol=1e-3)
    assert np.array_equal(lab, whole.argmax(0))


def test_segment_map_close_to_whole_image_and_keeps_georeference(sat_ckpt, tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    from pipelines.infer import make_backend

    img = random_frames(1, 160, 224, seed=7, block=16)[0]
    tif = tmp_path / "sat.tif"
    with rasterio.open(tif, "w", driver="GTiff", height=160, width=224, count=3, dtype="uint8",
                       crs="EPSG:32640", transform=from_origin(500000.0, 2770000.0, 0.5, 0.5)) as ds:
        ds.write(img.transpose(2, 0, 1))
    r = segment_map(sat_ckpt, tif, tmp_path / "map.png", crop=96, stride=64, progress=False)
    assert r.windows == 6 and r.georeferenced
    smap = read_map(tmp_path / "map.png")
    # ground metres: the UTM grid is 0.9996 of the ground on its central meridian (easting 500 km)
    assert smap.crs and "32640" in smap.crs and smap.meters_per_pixel == pytest.approx(0.5 / 0.9996, rel=1e-5)
    assert r.meters_per_pixel == smap.meters_per_pixel and not r.mpp_note
    assert smap.geotransform == (500000.0, 0.5, 0.0, 2770000.0, 0.0, -0.5)
    assert smap.classes == SAT_CLASSES and smap.labels.shape == (160, 224)
    eng = make_backend(sat_ckpt, "torch", "cpu")
    whole = eng.predict(img)
    assert np.mean(whole == smap.labels) > 0.9  # windows differ from the whole image only near their borders
    # exactly the sliding-window labels of the image (tested against brute force elsewhere), which this
    # untrained model makes mostly one class: a map of one class would not pass
    np.testing.assert_array_equal(smap.labels, sliding_window_labels(img, eng.logits, len(eng.classes), 96, 64, 2, False))
    assert len(np.unique(smap.labels)) > 1
    r2 = segment_map(sat_ckpt, tif, tmp_path / "new" / "map.tif", crop=96, stride=64, progress=False)  # folder made
    m2 = read_map(tmp_path / "new" / "map.tif")
    assert np.array_equal(m2.labels, smap.labels) and m2.geotransform == smap.geotransform and r2.georeferenced
    # an --mpp the georeference contradicts would write a map the localizer refuses: an error first
    with pytest.raises(FormatError, match=r"--mpp 2: .*sat.tif is georeferenced at 0.50\d* m/px on the ground; leave --mpp out"):
        segment_map(sat_ckpt, tif, tmp_path / "m3.png", mpp=2.0, crop=96, stride=64, progress=False)
    assert not (tmp_path / "m3.png").exists()
    assert segment_map(sat_ckpt, tif, tmp_path / "m4.png", mpp=0.5, crop=96, stride=64, progress=False).meters_per_pixel == 0.5
    # non-square pixels (0.5 x 1.5 m): --mpp does not make them usable (the map it wrote was refused later)
    tall = tmp_path / "tall.tif"
    with rasterio.open(tall, "w", driver="GTiff", height=160, width=224, count=3, dtype="uint8", crs="EPSG:32640",
                       transform=from_origin(500000.0, 2770000.0, 0.5, 1.5)) as ds:
        ds.write(img.transpose(2, 0, 1))
    with pytest.raises(FormatError, match=r"tall.tif: pixels of 0.5 x 1.5 CRS units.*expected square pixels"):
        segment_map(sat_ckpt, tall, tmp_path / "m5.png", mpp=0.5, crop=96, stride=64, progress=False)
    assert not (tmp_path / "m5.png").exists()
    # degrees: equal steps are not square on the ground (cos(lat) : 1), and --mpp does not make them so
    # (any --mpp was taken); steps square on the ground give their scale, which --mpp must match
    deg = tmp_path / "deg.tif"
    for dlon, name in ((1e-5, "deg.tif"), (1e-5 / np.cos(np.radians(25.0)), "deg_sq.tif")):
        with rasterio.open(tmp_path / name, "w", driver="GTiff", height=160, width=224, count=3, dtype="uint8",
                           crs="EPSG:4326", transform=rasterio.Affine(dlon, 0.0, 55.0, 0.0, -1e-5, 25.0)) as ds:
            ds.write(img.transpose(2, 0, 1))
    with pytest.raises(FormatError, match=r"deg.tif: geographic CRS EPSG:4326: .*1.01 x 1.11 m on the ground.*not square"):
        segment_map(sat_ckpt, deg, tmp_path / "m6.png", mpp=1.0, crop=96, stride=64, progress=False)
    with pytest.raises(FormatError, match=r"--mpp 5: .*deg_sq.tif is georeferenced at 1.11\d m/px on the ground"):
        segment_map(sat_ckpt, tmp_path / "deg_sq.tif", tmp_path / "m6.png", mpp=5.0, crop=96, stride=64, progress=False)
    assert not (tmp_path / "m6.png").exists()
    r6 = segment_map(sat_ckpt, tmp_path / "deg_sq.tif", tmp_path / "m6.png", crop=96, stride=64, progress=False)
    assert read_map(tmp_path / "m6.png").meters_per_pixel == r6.meters_per_pixel == pytest.approx(1.111, abs=2e-3)


def test_segment_map_leaves_the_images_nodata_unknown(sat_ckpt, tmp_path):
    """A scene's black collar (the GeoTIFF's nodata) was segmented as a class (building, here): a false map."""
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    img = random_frames(1, 96, 128, seed=5, block=16)[0].astype(np.uint16) * 16
    img[:, :40] = 0  # the collar
    tif = tmp_path / "sat.tif"
    with rasterio.open(tif, "w", driver="GTiff", height=96, width=128, count=3, dtype="uint16", nodata=0,
                       crs="EPSG:32640", transform=from_origin(500000.0, 2770000.0, 0.5, 0.5)) as ds:
        ds.write(img.transpose(2, 0, 1))
    r = segment_map(sat_ckpt, tif, tmp_path / "map.tif", crop=64, stride=48, progress=False)
    m = read_map(tmp_path / "map.tif")
    assert (m.labels[:, :40] == 255).all() and (m.labels[:, 40:] != 255).all()
    assert "3840 nodata pixels of the image left unknown (255)" in r.mpp_note
    from pipelines.segment_map import read_geo_image

    g = read_geo_image(tif)  # the stretch ignores the collar: the valid pixels' 99.5th percentile maps to 255
    assert g.valid is not None and not g.valid[:, :40].any() and g.rgb[:, 40:].max() == 255
    img[:] = 0
    with rasterio.open(tif, "w", driver="GTiff", height=96, width=128, count=3, dtype="uint16", nodata=0,
                       crs="EPSG:32640", transform=from_origin(500000.0, 2770000.0, 0.5, 0.5)) as ds:
        ds.write(img.transpose(2, 0, 1))
    with pytest.raises(FormatError, match=r"sat.tif: every pixel is nodata"):
        segment_map(sat_ckpt, tif, tmp_path / "m2.tif", crop=64, stride=48, progress=False)


def test_deep_images_are_stretched_to_8_bits_like_the_8_bit_image(tmp_path):
    """A 12-bit image in a 16-bit PNG or a uint16 GeoTIFF reads as the 8-bit image it came from
    (a fixed / 257 would leave it nearly black); 8-bit input is untouched."""
    import cv2

    from pipelines.segment_map import read_geo_image, stretch_to_uint8

    img8 = random_frames(1, 64, 80, seed=3, block=8)[0]
    img8[0, 0], img8[0, 1] = 0, 255  # full range, so the stretch maps it back exactly
    deep = (img8.astype(np.uint16) * 16 + 8)  # 12 significant bits: 8 ... 4088
    assert stretch_to_uint8(img8, "x") is img8
    back = stretch_to_uint8(deep, "x", 0.0, 100.0)
    assert back.dtype == np.uint8 and np.abs(back.astype(int) - img8).max() <= 1
    png = tmp_path / "deep.png"
    cv2.imwrite(str(png), cv2.cvtColor(deep, cv2.COLOR_RGB2BGR))
    got = read_geo_image(png).rgb
    assert got.dtype == np.uint8 and got.shape == img8.shape
    assert got.mean() > 0.8 * img8.mean() and np.corrcoef(got.ravel(), img8.ravel())[0, 1] > 0.99
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    tif = tmp_path / "deep.tif"
    with rasterio.open(tif, "w", driver="GTiff", height=64, width=80, count=3, dtype="uint16",
                       crs="EPSG:32640", transform=from_origin(500000.0, 2770000.0, 0.5, 0.5)) as ds:
        ds.write(deep.transpose(2, 0, 1))
    geo = read_geo_image(tif)
    assert np.array_equal(geo.rgb, got) and geo.crs and "32640" in geo.crs
    with pytest.raises(FormatError, match="no finite pixel"):
        stretch_to_uint8(np.full((4, 4, 3), np.nan, np.float32), "nan.tif")


def test_geotiff_bands_are_read_by_colour_interpretation_and_nan_is_nodata(tmp_path, capsys):
    """A GeoTIFF written B, G, R, NIR (colour interpretation says so) reads as the RGB image, not as
    its first three bands; a band order without red, green and blue named reads bands 1-3. A float
    GeoTIFF's NaN pixels are nodata though it declares none (they were segmented as the stretch's black)."""
    rasterio = pytest.importorskip("rasterio")
    from rasterio.enums import ColorInterp
    from rasterio.transform import from_origin

    from pipelines.segment_map import read_geo_image

    rgb = random_frames(1, 48, 64, seed=7, block=8)[0]
    nir = np.full(rgb.shape[:2], 200, np.uint8)
    kw = dict(driver="GTiff", height=48, width=64, count=4, dtype="uint8", crs="EPSG:32640",
              transform=from_origin(500000.0, 2770000.0, 0.5, 0.5))
    tif = tmp_path / "bgrn.tif"
    with rasterio.open(tif, "w", photometric="minisblack", **kw) as ds:
        ds.write(np.stack([rgb[..., 2], rgb[..., 1], rgb[..., 0], nir]))
        ds.colorinterp = [ColorInterp.blue, ColorInterp.green, ColorInterp.red, ColorInterp.undefined]
    assert np.array_equal(read_geo_image(tif).rgb, rgb)
    assert "colour interpretation does not name" not in capsys.readouterr().err
    plain = tmp_path / "plain.tif"
    with rasterio.open(plain, "w", photometric="minisblack", **kw) as ds:
        ds.write(np.stack([rgb[..., 0], rgb[..., 1], rgb[..., 2], nir]))
        ds.colorinterp = [ColorInterp.gray, ColorInterp.undefined, ColorInterp.undefined, ColorInterp.undefined]
    assert np.array_equal(read_geo_image(plain).rgb, rgb)
    assert "plain.tif: 4 bands, and its colour interpretation does not name red, green and blue" in capsys.readouterr().err

    flt = rgb.astype(np.float32) / 255.0
    flt[:10, :, 1] = np.nan  # one band's NaN makes the pixel nodata
    ftif = tmp_path / "float.tif"
    with rasterio.open(ftif, "w", **{**kw, "count": 3, "dtype": "float32"}) as ds:
        ds.write(flt.transpose(2, 0, 1))
    g = read_geo_image(ftif)
    assert g.valid is not None and not g.valid[:10].any() and g.valid[10:].all()


def test_segment_video_refuses_foreign_frames_and_overwrite_starts_afresh(uav_ckpt, tmp_path, capsys):
    from localize.formats import write_label_frame
    from pipelines.cli import main as cli_main

    video = write_video(tmp_path / "v.mp4", random_frames(4, 64, 64, seed=4))
    out = tmp_path / "labels"
    write_label_frame(out, 7, np.zeros((64, 64), np.uint8))  # frames from somewhere else, no segment.json
    (out / "1st_flight_notes.png").write_bytes(b"a user's own file")  # not a frame name: kept (review finding)
    with pytest.raises(ValueError, match=r"holds 1 label frame\(s\) but no segment.json"):
        segment_video(uav_ckpt, video, out, progress=False)
    # --overwrite deletes a segment-video run's frames only: these have no segment.json (a user's photos
    # 000500.png, another tool's frames), so it refuses instead (security review: they were deleted)
    with pytest.raises(ValueError, match=r"holds 1 NNNNNN.png file\(s\) but no segment.json: not a segment-video folder"):
        segment_video(uav_ckpt, video, out, overwrite=True, progress=False)
    assert (out / "000007.png").is_file()
    (out / "000007.png").unlink()
    (out / "2.png").write_bytes(b"not a frame name")  # a short digit name: neither judged nor deleted
    r = segment_video(uav_ckpt, video, out, progress=False)
    assert r.written == 4 and sorted(list_label_frames(out)) == [0, 1, 2, 3]
    write_label_frame(out / "elsewhere", 5, np.zeros((64, 64), np.uint8))
    (out / "preview").symlink_to(out / "elsewhere")  # a preview/ linking elsewhere is not followed by --overwrite
    r = segment_video(uav_ckpt, video, out, overwrite=True, progress=False)  # our own folder: starts afresh
    assert r.written == 4 and (out / "elsewhere" / "000005.png").is_file()
    assert (out / "1st_flight_notes.png").read_bytes() == b"a user's own file" and (out / "2.png").is_file()
    (out / "preview").unlink()
    # another video in the same place: its frames are not resumed into these labels
    write_video(video, random_frames(4, 64, 64, seed=9))
    with pytest.raises(ValueError, match=r"segment.json: the video file changed since these labels were made"):
        segment_video(uav_ckpt, video, out, progress=False)
    # the checkpoint's config (input scale, normalization) or weights edited since: refused too
    ck = tmp_path / "ck"
    shutil.copytree(uav_ckpt, ck)
    segment_video(ck, video, tmp_path / "lk", progress=False)
    cfg_text = (ck / "config.yaml").read_text()
    (ck / "config.yaml").write_text(cfg_text + "\n# edited\n")
    with pytest.raises(ValueError, match=r"segment.json: the config file changed since these labels were made"):
        segment_video(ck, video, tmp_path / "lk", progress=False)
    (ck / "config.yaml").write_text(cfg_text)
    st = (ck / "model.safetensors").stat()
    os.utime(ck / "model.safetensors", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # saved again
    with pytest.raises(ValueError, match=r"segment.json: the weights file changed since these labels were made"):
        segment_video(ck, video, tmp_path / "lk", progress=False)
    # the same with the checkpoint given by its weights file: it stands for the folder, fingerprints included
    # (it used to record none, so labels of other weights were resumed over)
    r = segment_video(ck / "model.safetensors", video, tmp_path / "lw", progress=False, limit=2)
    rec = json.loads((tmp_path / "lw" / "segment.json").read_text())
    assert rec["checkpoint"] == str(ck.resolve()) and {"weights", "config", "classes"} <= set(rec["inputs"])
    st = (ck / "model.safetensors").stat()
    os.utime(ck / "model.safetensors", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    with pytest.raises(ValueError, match=r"segment.json: the weights file changed since these labels were made"):
        segment_video(ck / "model.safetensors", video, tmp_path / "lw", progress=False)
    # a damaged record cannot vouch for the frames beside it: refused, not resumed over
    meta = (out / "segment.json").read_text()
    for bad, why in ((meta[: len(meta) // 2], "not valid JSON"), ("[1, 2]", "not a segment-video record")):
        (out / "segment.json").write_text(bad)
        with pytest.raises(ValueError, match=rf"segment.json: {why}.*use another --out folder or --overwrite"):
            segment_video(uav_ckpt, video, out, progress=False)
    # an overlay path that cannot be written: refused before the label folder is started
    (tmp_path / "afile").write_text("x")
    with pytest.raises(FormatError, match=r"--overlay's folder is a file"):
        segment_video(uav_ckpt, video, tmp_path / "o2", overlay=tmp_path / "afile" / "o.mp4", progress=False)
    assert not (tmp_path / "o2").exists()
    # through the CLI: a bad --size is exit code 2 with the expected form in the message
    capsys.readouterr()
    rc = cli_main(["segment-video", "--checkpoint", str(uav_ckpt), "--video", str(video), "--out", str(tmp_path / "o"),
                   "--size", "512by512", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "--size '512by512': expected WIDTHxHEIGHT" in err and not (tmp_path / "o").exists()


def test_onnx_graph_is_exported_again_when_the_weights_change(tmp_path):
    import os

    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    img = random_frames(1, 64, 64, seed=5)
    a = make_backend(ck, "onnx", "cpu").logits(img)
    (graph,) = list((ck / "onnx").glob("model_64x64*.onnx"))
    # retrained elsewhere: other weights, copied in with a date older than the export (cp -p, rsync -a)
    other = tiny_checkpoint(tmp_path / "other", UAV_CLASSES, "segformer", seed=1)
    shutil.copy2(other / "model.safetensors", ck / "model.safetensors")
    earlier = graph.stat().st_mtime - 1000
    os.utime(ck / "model.safetensors", (earlier, earlier))
    b = make_backend(ck, "onnx", "cpu").logits(img)
    ref = make_backend(ck, "torch", "cpu").logits(img)
    assert not np.allclose(a, b)  # not the stale graph's logits
    np.testing.assert_allclose(b, ref, rtol=0, atol=1e-3 * np.abs(ref).max())  # relative to the logits (~1e-3 here)
    assert len(list((ck / "onnx").glob("model_64x64*.onnx"))) == 1
    (graph,) = list((ck / "onnx").glob("model_64x64*.onnx"))
    t = graph.stat().st_mtime_ns
    make_backend(ck, "onnx", "cpu").logits(img)
    assert graph.stat().st_mtime_ns == t  # unchanged weights: the export is reused, not redone


def test_onnx_cache_sees_weights_swapped_with_their_size_and_date_kept(tmp_path, monkeypatch):
    """Weights above the stage fingerprint's content-hash limit (the demo's 15 MB), swapped for others of the
    same size with the date kept (cp -p): the graph is exported again. A backend that already exported a size
    exports a new size from the new weights, not from the model it loaded first."""
    import os

    import pipelines.stages as stages
    from pipelines.infer import make_backend

    monkeypatch.setattr(stages, "HASH_MAX_BYTES", 0)  # as for a big weights file: size and date only
    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    other = tiny_checkpoint(tmp_path / "other", UAV_CLASSES, "segformer", seed=1)
    w = ck / "model.safetensors"
    assert w.stat().st_size == (other / "model.safetensors").stat().st_size
    img, small = random_frames(1, 64, 64, seed=5), random_frames(1, 48, 48, seed=6)
    onnx = make_backend(ck, "onnx", "cpu")
    a = onnx.logits(img)
    st = w.stat()
    shutil.copyfile(other / "model.safetensors", w)
    os.utime(w, ns=(st.st_atime_ns, st.st_mtime_ns))  # the same size and date
    b = make_backend(ck, "onnx", "cpu").logits(img)
    ref = make_backend(ck, "torch", "cpu").logits(img)
    assert not np.allclose(a, b)
    np.testing.assert_allclose(b, ref, rtol=0, atol=1e-3 * np.abs(ref).max())
    ref_small = make_backend(ck, "torch", "cpu").logits(small)
    np.testing.assert_allclose(onnx.logits(small), ref_small, rtol=0, atol=1e-3 * np.abs(ref_small).max())


def test_damaged_checkpoints_are_clear_errors(tmp_path):
    import torch

    from seg import load_model

    src = tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer")

    def copy(name):
        d = tmp_path / name
        shutil.copytree(src, d)
        return d

    d = copy("noweights")
    (d / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"noweights/model.safetensors: weights missing"):
        load_model(d)
    d = copy("corrupt")
    (d / "model.safetensors").write_bytes(b"not a safetensors file at all")
    with pytest.raises(ValueError, match=r"corrupt/model.safetensors: not a valid safetensors file"):
        load_model(d)
    d = copy("othernet")
    unet = tiny_checkpoint(tmp_path / "unet", UAV_CLASSES, "unet")
    shutil.copy2(unet / "model.safetensors", d / "model.safetensors")
    with pytest.raises(ValueError, match=r"othernet/model.safetensors: model 'unet' differs from config model.name"):
        load_model(d)
    d = copy("damaged")  # tensor bytes overwritten, header intact: safetensors alone would load it
    w = d / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[-4096:-2048] = bytes(2048)
    w.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"damaged/model.safetensors: the tensor data does not match the checksum"):
        load_model(d)
    d = copy("named")  # a weights file named explicitly is the one loaded, not model.safetensors beside it
    other = tiny_checkpoint(tmp_path / "other", UAV_CLASSES, "segformer", seed=1)
    shutil.copy2(other / "model.safetensors", d / "epoch_3.safetensors")
    x = random_frames(1, 32, 32, seed=0)
    got = load_model(d / "epoch_3.safetensors", "cpu").predict_logits(x)
    assert torch.allclose(got, load_model(other, "cpu").predict_logits(x))
    assert not torch.allclose(got, load_model(d, "cpu").predict_logits(x))
    with pytest.raises(FileNotFoundError, match=r"named/nope.safetensors: weights missing"):
        load_model(d / "nope.safetensors")
    (d / "classes.json").write_bytes(b"\xff" + (d / "classes.json").read_bytes())
    with pytest.raises(ValueError, match=r"named/classes.json: expected"):
        load_model(d)


def test_weights_of_the_wrong_shape_and_bad_map_outputs_are_clear_errors(sat_ckpt, tmp_path, capsys):
    import torch
    from safetensors import safe_open
    from safetensors.torch import save_file

    from pipelines.cli import main as cli_main
    from seg import load_model

    d = tmp_path / "shape"
    shutil.copytree(sat_ckpt, d)
    w = d / "model.safetensors"
    with safe_open(str(w), framework="pt") as fh:
        meta = fh.metadata()
        state = {k: fh.get_tensor(k) for k in fh.keys()}
    key = next(k for k, v in state.items() if v.ndim == 4)
    state[key] = torch.zeros(tuple(s + 1 for s in state[key].shape))
    from seg.checkpoint import tensors_sha256

    save_file(state, str(w), metadata=dict(meta, sha256=tensors_sha256(state)))  # a consistent file, of the wrong shape
    with pytest.raises(ValueError, match=r"shape/model.safetensors: its metadata describes a model .* whose tensors "
                                         r"differ from the file's \(e.g. .* against "):
        load_model(d)
    img = tmp_path / "sat.png"
    import cv2

    cv2.imwrite(str(img), random_frames(1, 64, 64, seed=1)[0])
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    for out, msg in ((tmp_path / "map.jpg", "must end in .png"), (tmp_path / "adir", "must end in .png"),
                     (tmp_path / "afile" / "map.png", "--out's folder is a file")):
        capsys.readouterr()
        rc = cli_main(["segment-map", "--checkpoint", str(sat_ckpt), "--image", str(img), "--out", str(out), "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err, err
    assert not (tmp_path / "map.jpg").exists()


def test_os_errors_are_exit_code_2_with_the_path(tmp_path, capsys):
    from pipelines.cli import main as cli_main

    (tmp_path / "afile").write_text("x")
    rc = cli_main(["synth", "city", "--size", "64x64", "--seed", "0", "--out", str(tmp_path / "afile")])
    err = capsys.readouterr().err
    assert rc == 2 and "swapf synth city: error:" in err and "afile" in err


@pytest.mark.parametrize("backend", ["onnx", "torch"])
def test_backends_split_big_batches_on_cpu(uav_ckpt, monkeypatch, backend):
    import pipelines.infer as infer

    imgs = random_frames(5, 64, 64, seed=3)
    whole = infer.make_backend(uav_ckpt, backend, "cpu").predict(imgs)
    monkeypatch.setattr(infer, "CPU_RUN_PIXELS", 2 * 64 * 64)  # two 64 x 64 frames per run
    eng = infer.make_backend(uav_ckpt, backend, "cpu")
    sizes = []
    if backend == "onnx":
        target, name = eng.session(64, 64), "run"
        count = lambda names, feed: len(feed["images"])  # noqa: E731
    else:
        target, name = eng.model, "predict"
        count = lambda x: len(x)  # noqa: E731
    real = getattr(target, name)
    monkeypatch.setattr(target, name, lambda *a: sizes.append(count(*a)) or real(*a))
    split = eng.predict(imgs)
    assert sizes == [2, 2, 1] and split.shape == (5, 64, 64)
    np.testing.assert_array_equal(split, whole)
    assert np.array_equal(eng.predict(imgs[0]), whole[0])  # a single frame (H, W, 3) still works
    assert eng.logits(imgs).shape == (5, len(UAV_CLASSES), 64, 64) and eng.logits(imgs[0]).shape[0] == 1
    assert infer.frames_per_run(64, 64, 0.5, "cpu") == 8 and infer.frames_per_run(64, 64, 1.0, "cuda") > 5
    with pytest.raises(ValueError, match=r"expected \(B, H, W, 3\) or \(H, W, 3\) uint8 RGB"):
        eng.predict(np.zeros((64, 64), np.uint8))
    # a 0..1 float image was read as near black (different labels, no word)
    with pytest.raises(ValueError, match=r"predict: images of dtype float64, expected uint8 RGB in 0\.\.255"):
        eng.predict(imgs / 255.0)
    with pytest.raises(ValueError, match=r"predict: images of dtype float32, expected uint8 RGB in 0\.\.255"):
        eng.logits(imgs[0].astype(np.float32))


def test_a_failed_write_stops_segment_video_with_its_error(uav_ckpt, tmp_path, monkeypatch):
    import pipelines.segment_video as sv

    video = write_video(tmp_path / "v.mp4", random_frames(9, 64, 64, seed=2))
    real = sv.write_label_frame

    def failing(folder, k, lab):
        if k == 4:
            raise OSError(f"{folder}: no space left on device")
        return real(folder, k, lab)

    monkeypatch.setattr(sv, "write_label_frame", failing)
    with pytest.raises(OSError, match="no space left"):  # raised in the writer thread, reported by the caller
        segment_video(uav_ckpt, video, tmp_path / "labels", batch=2, progress=False)
    assert sorted(list_label_frames(tmp_path / "labels")) == [0, 1, 2, 3]
    assert not list((tmp_path / "labels").glob(".*.tmp"))
    monkeypatch.setattr(sv, "write_label_frame", real)
    r = segment_video(uav_ckpt, video, tmp_path / "labels", batch=2, progress=False)  # resumes after the failure
    assert (r.resumed, r.written) == (4, 5) and r.frames == list(range(9))


def test_onnx_graph_is_exported_again_when_the_checkpoint_config_changes(tmp_path):
    """The input scale lives in config.yaml: editing it (same weights) must not reuse the old graph."""
    import yaml

    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    img = random_frames(1, 64, 64, seed=5)
    a = make_backend(ck, "onnx", "cpu").logits(img)
    cfg = yaml.safe_load((ck / "config.yaml").read_text())
    cfg["model"]["input_scale"] = 0.5
    (ck / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    b = make_backend(ck, "onnx", "cpu").logits(img)
    ref = make_backend(ck, "torch", "cpu").logits(img)
    scale = float(np.abs(ref).max())
    assert not np.allclose(a, ref, rtol=0, atol=1e-2 * scale)  # the edit changes the logits, so the check can fail
    np.testing.assert_allclose(b, ref, rtol=0, atol=1e-3 * scale)


def test_onnx_exports_of_other_sizes_are_kept_and_killed_exports_swept(tmp_path):
    """The cache clean-up removes older graph versions of the same size only: 64 x 6 is not 64 x 64."""
    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    make_backend(ck, "onnx", "cpu").logits(random_frames(1, 64, 64, seed=5))
    killed = ck / "onnx" / ".model_64x6.v0.onnx.abc123.tmp"
    killed.write_bytes(b"half an export")
    old = time.time() - 2 * 3600
    os.utime(killed, (old, old))
    writing = ck / "onnx" / ".model_64x6.v0.onnx.def456.tmp"  # another process's export, being written now
    writing.write_bytes(b"an export in progress")
    make_backend(ck, "onnx", "cpu").logits(random_frames(1, 6, 64, seed=5))
    names = sorted(p.name for p in (ck / "onnx").glob("*.onnx"))
    assert any(n.startswith("model_64x64.") for n in names) and any(n.startswith("model_64x6.") for n in names), names
    assert not killed.exists() and writing.exists()


def test_onnx_cuda_provider_that_cannot_start_is_not_taken_for_cuda(tmp_path, monkeypatch):
    """onnxruntime-gpu whose CUDA provider fails to start falls back to the CPU with a log line only:
    auto then warns and says cpu (it said cuda); cuda is an error naming the setting. The export's
    check runs on the providers the graph will run on (it took CUDA for device cpu too), and a
    killed export leaves no stamp that an old graph could pass with."""
    import onnxruntime as ort

    import pipelines.infer as infer
    import seg.export as E
    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    asked = []
    real = ort.InferenceSession

    def session(path, sess_options=None, providers=None):  # a GPU runtime whose CUDA provider fails
        asked.append(list(providers))
        return real(path, sess_options=sess_options, providers=["CPUExecutionProvider"])

    monkeypatch.setattr(ort, "get_available_providers", lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"])
    monkeypatch.setattr(ort, "InferenceSession", session)
    img = random_frames(1, 64, 64, seed=5)
    b = make_backend(ck, "onnx", "cpu")
    b.predict(img)
    assert asked and all(a == ["CPUExecutionProvider"] for a in asked), asked  # the check too
    asked.clear()
    b = make_backend(ck, "onnx", "auto")
    assert b.device == "cuda"
    with pytest.warns(UserWarning, match="could not start its CUDAExecutionProvider.*runs on the CPU"):
        lab = b.predict(img)
    assert b.device == "cpu" and lab.shape == (1, 64, 64) and asked[0][0] == "CUDAExecutionProvider"
    with pytest.raises(ValueError, match=r"segment.device cuda: onnxruntime could not start its CUDAExecutionProvider"):
        make_backend(ck, "onnx", "cuda", device_option="segment.device").predict(img)

    stamp = next((ck / "onnx").glob("model_64x64.v*.weights.json"))
    stamp.write_text('{"weights": "another export"}\n')  # the graph must be exported again

    def killed(model, path, h, w):
        raise KeyboardInterrupt  # killed mid-export

    monkeypatch.setattr(E, "export_onnx", killed)
    with pytest.raises(KeyboardInterrupt):
        infer.OnnxBackend(ck, "cpu").predict(img)
    assert not stamp.exists()


def test_stretch_in_strips_equals_the_whole_image_formula():
    """The stretch runs in row strips (bounded float temporaries); the result is the one-shot formula's."""
    from pipelines.segment_map import stretch_to_uint8

    rng = np.random.default_rng(0)
    deep = rng.integers(0, 4096, (1500, 1100, 3)).astype(np.uint16)  # ~5 M values: more than one strip
    deep[7, 9] = 4095
    out = stretch_to_uint8(deep, "x", 0.0, 100.0)
    lo, hi = float(deep.min()), float(deep.max())
    ref = np.clip((deep.astype(np.float32) - lo) * np.float32(255.0 / (hi - lo)), 0, 255).round().astype(np.uint8)
    np.testing.assert_array_equal(out, ref)


def test_frames_past_an_underestimated_frame_count_are_read(tmp_path, monkeypatch):
    """MKV / WebM headers estimate the frame count: the frames after it are read, and the note says so."""
    from dataclasses import replace

    from pipelines import video as V

    path = write_video(tmp_path / "v.mp4", random_frames(9, 64, 64, seed=2))
    real = V.probe_video
    monkeypatch.setattr(V, "probe_video", lambda p: replace(real(p), frames=6))
    s = V.VideoStream(path)
    assert [k for k, _ in s.frames()] == list(range(9))
    assert s.missing_after is None and s.beyond_announced == 3
    assert any("announces 6 frames but 3 more followed" in w for w in s.problems())


def test_onnx_cache_is_exported_again_by_other_model_code(tmp_path, monkeypatch):
    """The cached graph's stamp holds a hash of the code that builds and exports the model: with other
    code (an edited seg/ module, another swapf version) the graph is exported again, not reused."""
    import pipelines.infer as infer
    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    img = random_frames(1, 64, 64, seed=5)
    make_backend(ck, "onnx", "cpu").logits(img)
    graph = next((ck / "onnx").glob("model_64x64.v*.onnx"))
    t0 = graph.stat().st_mtime_ns
    make_backend(ck, "onnx", "cpu").logits(img)
    assert graph.stat().st_mtime_ns == t0  # the same code: reused
    monkeypatch.setattr(infer, "MODEL_CODE", ("seg.models",))  # stands for other model code
    make_backend(ck, "onnx", "cpu").logits(img)
    assert graph.stat().st_mtime_ns != t0


def test_a_frame_of_another_size_mid_stream_is_resized_and_reported(uav_ckpt, tmp_path, monkeypatch):
    """A stream that changes resolution part-way (some phone recordings): the odd frames are resized to the
    header's size and reported, not a numpy error from stacking the batch."""
    import cv2

    from pipelines.video import VideoStream

    video = write_video(tmp_path / "v.avi", random_frames(6, 64, 64, seed=2), fourcc="MJPG")
    real = VideoStream.frames

    def frames(self, skip=None):
        for k, img in real(self, skip):
            yield k, (cv2.resize(img, (80, 48)) if img is not None and k in (2, 3) else img)

    monkeypatch.setattr(VideoStream, "frames", frames)
    r = segment_video(uav_ckpt, video, tmp_path / "labels", batch=4, progress=False)
    assert r.frames == list(range(6)) and all(v.shape == (64, 64) for v in _labels(tmp_path / "labels").values())
    assert any("2 frame(s) (first 2) are not the 64x64" in w for w in r.warnings), r.warnings


def test_onnx_auto_on_a_cuda_machine_without_the_gpu_runtime_says_so(uav_ckpt, monkeypatch):
    """device auto with PyTorch seeing CUDA but the CPU-only onnxruntime: onnx ran on the CPU without a
    word (review finding); it warns, naming the wheel to install. With the GPU runtime, no warning."""
    import warnings

    import onnxruntime as ort
    import torch

    from pipelines.infer import make_backend

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(ort, "get_available_providers", lambda: ["CPUExecutionProvider"])
    with pytest.warns(UserWarning, match=r"onnxruntime has no CUDAExecutionProvider.*'onnxruntime-gpu'"):
        b = make_backend(uav_ckpt, "onnx", "auto")
    assert b.device == "cpu"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert make_backend(uav_ckpt, "onnx", "cpu").device == "cpu"  # asked for the CPU: nothing to say
        monkeypatch.setattr(ort, "get_available_providers", lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"])
        assert make_backend(uav_ckpt, "onnx", "auto").device == "cuda"


def test_an_interrupted_resume_keeps_the_record_and_an_unread_video_does_not_block_its_fix(uav_ckpt, tmp_path,
                                                                                        monkeypatch):
    """A resume wrote a fresh record at its start (no frames, last frame -1): interrupted, it lost what the
    finished run had found (a stride's skipped frames: swapf localize then refused the folder). A run that
    read no frame left a record with the broken video's fingerprint, which refused the repaired video."""
    import json

    from pipelines import video as V

    video = write_video(tmp_path / "v.mp4", random_frames(8, 64, 64, seed=3))
    out = tmp_path / "labels"
    done = segment_video(uav_ckpt, video, out, stride=2, progress=False)
    record = json.loads((out / "segment.json").read_text())
    assert record["frames"] == [0, 2, 4, 6] and record["complete"]

    def interrupted(self, skip=None):
        raise KeyboardInterrupt
        yield  # noqa: unreachable - a generator

    monkeypatch.setattr(V.VideoStream, "frames", interrupted)
    with pytest.raises(KeyboardInterrupt):
        segment_video(uav_ckpt, video, out, stride=2, previews=True, progress=False)
    monkeypatch.undo()
    kept = json.loads((out / "segment.json").read_text())
    assert (kept["frames"], kept["last_frame"], kept["damaged"]) == (done.frames, done.last_frame, done.damaged)
    # a video with no readable frame, then the same path repaired
    bad = tmp_path / "b.avi"
    import cv2

    w = cv2.VideoWriter(str(bad), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 64))
    w.release()
    with pytest.raises(FormatError, match="no frame could be read"):
        segment_video(uav_ckpt, bad, tmp_path / "l2", progress=False)
    write_video(bad, random_frames(3, 64, 64, seed=4), fourcc="MJPG")
    assert segment_video(uav_ckpt, bad, tmp_path / "l2", progress=False).frames == [0, 1, 2]


def test_segment_map_takes_a_rotated_grid_without_a_crs_at_its_full_pixel_size(sat_ckpt, tmp_path):
    """A GeoTIFF with a rotated geotransform and no CRS: the map's scale is the grid's pixel size (0.5 m
    here), as read_map takes it, not its cosine part (0.433 m at 30 deg)."""
    rasterio = pytest.importorskip("rasterio")
    import math

    from rasterio.transform import Affine

    a = math.radians(30)
    img = random_frames(1, 64, 96, seed=3, block=16)[0]
    tif = tmp_path / "rot.tif"
    with rasterio.open(tif, "w", driver="GTiff", height=64, width=96, count=3, dtype="uint8",
                       transform=Affine(0.5 * math.cos(a), 0.5 * math.sin(a), 1000.0,
                                        0.5 * math.sin(a), -0.5 * math.cos(a), 2000.0)) as ds:
        ds.write(img.transpose(2, 0, 1))
    r = segment_map(sat_ckpt, tif, tmp_path / "map.tif", crop=64, stride=48, progress=False)
    assert r.meters_per_pixel == pytest.approx(0.5)
    assert read_map(tmp_path / "map.tif").meters_per_pixel == pytest.approx(0.5)


def test_the_onnx_backend_checks_classes_json_even_with_a_cached_graph(sat_ckpt, tmp_path):
    """The onnx backend read classes.json alone and, once a graph was exported, never loaded the weights: an
    edited classes.json relabelled the output silently (torch refused it). Now both refuse it; and a cached
    graph whose classes differ from the checkpoint's is an error, not a relabelled map."""
    import json
    import shutil

    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(sat_ckpt, ck)
    eng = make_backend(ck, "onnx", "cpu")
    img = random_frames(1, 64, 64, seed=1)[0]
    eng.predict(img)  # exports and caches the graph
    classes = json.loads((ck / "classes.json").read_text())["classes"]
    (ck / "classes.json").write_text(json.dumps({"classes": classes[::-1]}))
    for backend in ("torch", "onnx"):
        with pytest.raises(ValueError, match=r"classes.json: classes .* differ from .*config.yaml classes"):
            make_backend(ck, backend, "cpu")
    (ck / "classes.json").write_text(json.dumps({"classes": classes}))
    eng = make_backend(ck, "onnx", "cpu")
    eng.classes = tuple(classes[::-1])  # what the graph is checked against
    with pytest.raises(ValueError, match=r"the exported graph's classes .* differ from the checkpoint's"):
        eng.predict(img)


def test_a_png_with_transparency_leaves_its_transparent_pixels_unknown(sat_ckpt, tmp_path):
    """A PNG's alpha is what a GeoTIFF's alpha band is: transparent pixels were segmented as a class."""
    import cv2

    rgb = random_frames(1, 64, 96, seed=5, block=16)[0]
    rgba = np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)])
    rgba[:20, :, :3] = 0
    rgba[:20, :, 3] = 0  # the top rows transparent black
    assert cv2.imwrite(str(tmp_path / "sat.png"), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    segment_map(sat_ckpt, tmp_path / "sat.png", tmp_path / "map.png", crop=64, stride=48, progress=False)
    m = read_map(tmp_path / "map.png")
    assert (m.labels[:20] == 255).all() and (m.labels[20:] != 255).all()
    rgba[..., 3] = 0
    assert cv2.imwrite(str(tmp_path / "clear.png"), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    with pytest.raises(FormatError, match=r"clear.png: every pixel is transparent"):
        segment_map(sat_ckpt, tmp_path / "clear.png", tmp_path / "m2.png", crop=64, stride=48, progress=False)


def test_onnx_backend_caches_in_the_user_cache_when_the_checkpoint_folder_is_read_only(uav_ckpt, tmp_path, monkeypatch):
    """A checkpoint on a read-only mount (or another user's): the onnx backend, swapf run's default, failed
    with EROFS writing <checkpoint>/onnx/. It now caches in $XDG_CACHE_HOME/swapf/onnx/<name>-<key>."""
    import os

    from pipelines.infer import make_backend, onnx_cache_dir

    ck = tmp_path / "ro_ck"
    shutil.copytree(uav_ckpt, ck, ignore=shutil.ignore_patterns("onnx"))
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p).startswith(str(ck)) else real_access(p, mode))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    want = onnx_cache_dir(ck)
    assert want.parent == tmp_path / "cache" / "swapf" / "onnx" and want.name.startswith("ro_ck-")
    img = random_frames(1, 64, 64, seed=5)
    got = make_backend(ck, "onnx", "cpu").logits(img)
    ref = make_backend(ck, "torch", "cpu").logits(img)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-3 * np.abs(ref).max())
    assert list(want.glob("model_64x64*.onnx")) and not (ck / "onnx").exists()
    assert onnx_cache_dir(uav_ckpt) == uav_ckpt / "onnx"  # a writable checkpoint keeps its own folder


def test_a_header_announcing_absurdly_many_frames_does_not_read_on_without_end(tmp_path, monkeypatch):
    """A 28 KB Matroska file whose header claimed 2.5e10 frames: after its real frames, every failed read
    was counted as a damaged frame until memory ran out (security review). A frame takes at least one
    byte of the file, so no more frames than bytes are expected; the rest is the video's missing tail."""
    import dataclasses

    import pipelines.video as pv

    video = write_video(tmp_path / "v.mp4", random_frames(6, 32, 32, seed=1))
    real = pv.probe_video
    monkeypatch.setattr(pv, "probe_video", lambda p: dataclasses.replace(real(p), frames=25_000_000_000))
    grabs = [0]

    class Counting:  # the decoder, counting its reads
        def __init__(self, cap):
            self.cap = cap

        def grab(self):
            grabs[0] += 1
            return self.cap.grab()

        def __getattr__(self, name):
            return getattr(self.cap, name)

    real_open = pv._open
    monkeypatch.setattr(pv, "_open", lambda path: Counting(real_open(path)))
    s = pv.VideoStream(video)
    got = [i for i, _ in s.frames()]
    assert got == list(range(6))
    # no more reads than the file has bytes (and the few of the timestamp check before)
    assert 6 < grabs[0] <= video.stat().st_size + 16, grabs[0]
    assert s.missing_after == 6 and s.damaged == []  # reported as a missing tail, not billions of damaged frames


def test_an_onnx_graph_received_with_a_checkpoint_is_exported_again_not_run(tmp_path):
    """A checkpoint folder from someone else may hold any graph with a stamp they wrote (its fields are the
    weights' public fingerprint): it was run as the model (security review: every pixel labelled class 5).
    Stamps carry an HMAC under this user's key over the fields and the graph's own hash."""
    import json

    from pipelines.infer import make_backend

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    img = random_frames(1, 64, 64, seed=5)
    ref = make_backend(ck, "torch", "cpu").logits(img)
    make_backend(ck, "onnx", "cpu").logits(img)
    (graph,) = list((ck / "onnx").glob("model_64x64*.onnx"))
    stamp = graph.with_suffix(".weights.json")
    fields = json.loads(stamp.read_text())
    assert set(fields) >= {"weights", "code", "mac"}
    # the sender's graph: another model's (here: other weights), with a stamp of this checkpoint's fields
    other = tiny_checkpoint(tmp_path / "other", UAV_CLASSES, "segformer", seed=1)
    make_backend(other, "onnx", "cpu").logits(img)
    (evil,) = list((other / "onnx").glob("model_64x64*.onnx"))
    shutil.copy(evil, graph)
    for forged in ({k: v for k, v in fields.items() if k != "mac"}, {**fields, "mac": "0" * 64}, fields):
        stamp.write_text(json.dumps(forged))
        shutil.copy(evil, graph)
        got = make_backend(ck, "onnx", "cpu").logits(img)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-3 * np.abs(ref).max())  # this checkpoint's model


def test_a_damaged_short_stamp_key_is_replaced_not_used(tmp_path, monkeypatch):
    """An empty key file (a crash before its bytes reached the disk) was read back and kept: every MAC was
    then one anyone could compute (review of this change). A key under 32 bytes is replaced."""
    from pipelines import infer

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    (tmp_path / "swapf").mkdir()
    (tmp_path / "swapf" / "onnx-stamp.key").write_bytes(b"")
    key = infer._stamp_key()
    assert len(key) >= 32 and (tmp_path / "swapf" / "onnx-stamp.key").read_bytes() == key
    assert infer._stamp_key() == key  # kept from then on


def test_ffmpeg_log_lines_are_off_unless_the_user_asks_for_them(tmp_path):
    """A damaged video made FFmpeg print its own lines (``[mjpeg @ 0x...] error count: 64``) among swapf's
    warnings, which say what they mean; OPENCV_FFMPEG_LOGLEVEL set by the user still shows them."""
    import os
    import subprocess
    import sys

    video = write_video(tmp_path / "v.avi", random_frames(10, 64, 64, seed=0), fourcc="MJPG")
    data = video.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    code = ("from pathlib import Path; from pipelines.video import VideoStream; "
            f"print('frames', len([i for i, _ in VideoStream(Path({str(cut)!r})).frames()]))")
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_FFMPEG_LOGLEVEL"}
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    quiet = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=120)
    loud = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, timeout=120,
                          env={**env, "OPENCV_FFMPEG_LOGLEVEL": "24"})
    assert quiet.returncode == loud.returncode == 0, quiet.stderr + loud.stderr
    assert "error count" in loud.stdout + loud.stderr  # the damage is there for FFmpeg to talk about
    assert "error count" not in quiet.stdout + quiet.stderr and "@ 0x" not in quiet.stderr
    assert quiet.stdout.strip().startswith("frames ")
