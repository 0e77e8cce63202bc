"""Turn a flight video into per-frame UAV label maps (``LABELS/000000.png`` ...).

Frames are decoded one at a time (OpenCV), run through the segmenter in batches and written as
label PNGs in the swapf format (uint8 class ids of the checkpoint's classes, 255 = unknown), each
atomically (temporary file + rename). The writing (PNG encoding, previews, overlay) runs in one
background thread, in frame order, while the next batch is decoded and segmented. Memory holds a few
batches, whatever the video's length.

Resumable: a frame whose PNG exists is not segmented again, so an interrupted run continues where it
stopped. ``LABELS/segment.json`` records the checkpoint, classes, size and stride, and the video's and
weights' fingerprints; a later run into the same folder with other settings, or after the video or the
weights changed, is refused (``--overwrite`` starts afresh). Damaged frames (not
decodable) are skipped and reported; a truncated video's missing tail is reported, the rest processed.

Options: ``--previews`` writes colour previews in ``LABELS/preview/``; ``--overlay FILE.mp4`` writes
the video with the labels blended over it.

Example::

    swapf segment-video --checkpoint checkpoints/segformer_b0_dubai-uav7-256_demo \\
        --video runs/demo/flight/video.mp4 --out runs/demo/labels --batch 4 --backend onnx
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from localize.argtypes import out_path, positive_int
from localize.formats import (
    _FRAME_RE, FormatError, atomic_write_text, check_writable, frame_name, list_label_frames, read_label_png,
    write_label_frame, write_png,
)
from localize.taxonomy import colorize
from pipelines.video import VideoFileWriter, VideoStream

META = "segment.json"
WRITE_QUEUE = 2  # batches that may wait for the writer thread


@dataclass
class SegmentVideoResult:
    """What a segment-video run did (also written to ``LABELS/segment.json``)."""

    out: str
    video: str
    checkpoint: str
    classes: list[str]
    size: Optional[list[int]]
    stride: int
    backend: str
    device: str
    announced_frames: int
    frames: list[int] = field(default_factory=list)  # every frame with a label PNG, old and new
    written: int = 0  # segmented in this run
    resumed: int = 0  # already there, not redone
    damaged: list[int] = field(default_factory=list)
    missing_after: Optional[int] = None
    last_frame: int = -1  # the last video frame read in this run (segmented or skipped by the stride)
    seconds: float = 0.0
    #: of those, exporting the onnx graph and starting its session (once per checkpoint and size)
    setup_seconds: float = 0.0
    fps: float = 0.0  # frames segmented per second in this run (decode + inference + writing; setup left out)
    complete: bool = False
    # fingerprints (pipelines.stages.fingerprint) of the video and the checkpoint's weights: a folder made
    # from other ones is not resumed into
    inputs: dict = field(default_factory=dict)
    run_key: Optional[str] = None  # set by `swapf run`: its segment stage's parameters and inputs
    warnings: list[str] = field(default_factory=list)


def trained_crop(ckpt: Path) -> Optional[int]:
    """The frame size a seg checkpoint was trained on (its config's data.crop_size), or None."""
    try:
        from seg.config import load_seg_config

        return int(load_seg_config(str(ckpt / "config.yaml")).data.crop_size)
    except Exception:  # no config, or one of another version: nothing to compare
        return None


def parse_size(text: Optional[str]) -> Optional[tuple[int, int]]:
    """``'512x384'`` -> (512, 384) (width, height); None stays None."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 512x512") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"--size {text!r}: expected positive width and height")
    return w, h


class _Overlay:
    """The colour overlay video, written to a temporary file and renamed when complete. Frames missing
    between two written ones (damaged, or dropped by the decoder) are filled with the last frame, and
    those before the first with the first, so the overlay keeps the source's timing."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float, stride: int = 1):
        self.video = VideoFileWriter(path, size, fps, pad_odd=True)  # a picture: an odd size padded, not cropped
        self.stride, self.last_k, self.last = stride, None, None

    def write(self, k: int, rgb: np.ndarray, labels: np.ndarray, classes: Sequence[str]) -> None:
        blend = (0.5 * rgb + 0.5 * colorize(labels, classes)).astype(np.uint8)
        if self.last_k is None:  # frames lost before the first one: its copies hold their place
            for _ in range(k // self.stride):
                self.video.write(blend[..., ::-1])
        elif k > self.last_k + self.stride:  # a gap: hold the last frame through it
            for _ in range((k - self.last_k) // self.stride - 1):
                self.video.write(self.last)
        self.last = np.ascontiguousarray(blend[..., ::-1])
        self.last_k = k if self.last_k is None else max(self.last_k, k)
        self.video.write(self.last)

    def close(self, ok: bool) -> None:
        self.video.close(ok)


def _frames_in(out: Path) -> dict:
    """The NNNNNN.png frames in ``out`` (none when it does not exist or holds none)."""
    try:
        return list_label_frames(out)
    except FormatError:
        return {}


def _check_meta(out: Path, want: dict, overwrite: bool) -> Optional[dict]:
    """Refuse a record of other settings or inputs beside existing frames; returns the earlier record when
    this run resumes it (None otherwise). A record beside no label frame (a run that read none) protects
    nothing and does not block the next run."""
    p = out / META
    if overwrite:  # the frames of an earlier segment-video run only (NNNNNN.png beside its segment.json)
        if not p.is_file():
            existing = _frames_in(out)
            if existing:  # a user's own NNNNNN.png images (photos, another tool's frames) are not deleted
                raise ValueError(f"{out}: holds {len(existing)} NNNNNN.png file(s) but no {META}: not a "
                                 "segment-video folder, so --overwrite does not delete them; use another --out folder")
            return None
        for d in (out, out / "preview"):
            if d.is_symlink() or not d.is_dir():  # a preview/ that links elsewhere: not followed
                continue
            for f in d.glob("[0-9]*.png"):
                if _FRAME_RE.match(f.name):
                    f.unlink()
        return None
    if p.is_file():
        try:
            frames_here = any(_FRAME_RE.match(f.name) for f in out.iterdir())
        except OSError:
            frames_here = False
        if not frames_here:
            return None
        try:
            old = json.loads(p.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            old = e
        if not isinstance(old, dict) or not isinstance(old.get("inputs", {}), dict):
            why = f"not valid JSON ({old})" if isinstance(old, Exception) else "not a segment-video record (a JSON object)"
            raise ValueError(f"{p}: {why}, so the label frames beside it cannot be checked against this run's "
                             "settings; use another --out folder or --overwrite to start afresh")
        for k in ("checkpoint", "classes", "size", "stride", "video", "backend"):
            if k in old and old[k] != want[k]:
                raise ValueError(f"{p}: field {k!r} is {old[k]!r} but this run has {want[k]!r}: these labels were made "
                                 "with other settings; use another --out folder or --overwrite to start afresh")
        for k, v in old.get("inputs", {}).items():
            if want["inputs"].get(k) != v:
                raise ValueError(f"{p}: the {k} file changed since these labels were made (its size, modification "
                                 "time or content); use another --out folder or --overwrite to start afresh")
        return old
    else:
        existing = _frames_in(out)
        if existing:
            raise ValueError(f"{out}: holds {len(existing)} label frame(s) but no {META}; refusing to mix them with "
                             "this run's frames (use another --out folder, or delete them: they are not a segment-video "
                             "run's, so --overwrite does not)")


def _png_complete(p: Path) -> bool:
    """Whether a PNG file is whole: its signature, and its last chunk the IEND chunk (12 bytes). Cheap: a
    resumed run checks every finished frame."""
    try:
        with open(p, "rb") as fh:
            head = fh.read(8)
            fh.seek(0, os.SEEK_END)
            if fh.tell() < 8 + 12 * 2:
                return False
            fh.seek(-12, os.SEEK_END)
            tail = fh.read(12)
    except OSError:
        return False
    return head == b"\x89PNG\r\n\x1a\n" and tail == b"\x00\x00\x00\x00IEND\xaeB`\x82"


def segment_video(checkpoint, video, out, stride: int = 1, size: Optional[tuple[int, int]] = None, batch: int = 4,
                  backend: str = "torch", device: str = "auto", threads: Optional[int] = None, previews: bool = False,
                  overlay=None, overwrite: bool = False, expected_classes: Optional[Sequence[str]] = None,
                  progress: bool = True, limit: Optional[int] = None, engine=None,
                  run_key: Optional[str] = None, section: Optional[str] = None) -> SegmentVideoResult:
    """Segment every ``stride``-th frame of ``video`` into label PNGs in ``out``.

    Parameters
    ----------
    checkpoint : seg checkpoint folder (``model.safetensors``, ``config.yaml``, ``classes.json``)
    video : video file (anything OpenCV/FFmpeg reads)
    out : label folder; frame k is ``out/{k:06d}.png`` (k = index in the video)
    stride : segment frames 0, stride, 2 stride, ...
    size : (width, height) to resize frames to before inference (labels have this size); None = native
    batch : frames per inference batch
    backend, device, threads : see :func:`pipelines.infer.make_backend`
    previews : also write colour previews in ``out/preview/``
    overlay : path of an overlay mp4 (labels blended over the frames), or None
    overwrite : delete earlier frames in ``out`` instead of resuming
    expected_classes : raise when the checkpoint's classes differ (the pipeline config's classes)
    limit : stop after segmenting this many new frames (a controlled interruption, for tests)
    engine : an already built backend (skips loading)
    run_key : recorded in ``segment.json`` (``swapf run`` resumes only a folder of the same key)
    section : the config section whose ``checkpoint`` and ``device`` errors name (``swapf run``: ``segment``),
        else the options ``--checkpoint`` and ``--device``

    Returns
    -------
    SegmentVideoResult, also written to ``out/segment.json``
    """
    import cv2
    from tqdm import tqdm

    from pipelines.infer import check_classes, make_backend, setting_names

    if stride < 1 or batch < 1:
        raise ValueError(f"stride {stride} and batch {batch}: expected positive integers")
    from seg.checkpoint import checkpoint_dir

    # the folder (a model.safetensors given stands for it): segment.json fingerprints its files
    checkpoint = checkpoint_dir(checkpoint, setting_names(section)[0])
    out = Path(out)
    check_writable(out)
    if overlay:
        check_writable(Path(overlay).parent, "--overlay's folder")
        if Path(overlay).is_dir():
            raise FormatError(f"{overlay}: --overlay is a folder, expected the path of an .mp4 file to write")
        if Path(overlay).suffix.lower() != ".mp4":
            raise FormatError(f"{overlay}: --overlay must end in .mp4 (an mp4v video is written)")
        if Path(overlay).resolve() == Path(video).resolve():
            raise FormatError(f"{overlay}: --overlay is the input video itself; expected another file to write")
    stream = VideoStream(video)  # raises a clear FormatError for a video that cannot be opened
    eng = engine or make_backend(checkpoint, backend, device, threads, expected_classes, "the configured UAV classes",
                                 *setting_names(section))
    if engine is not None:
        check_classes(checkpoint, eng.classes, expected_classes, "the configured UAV classes")
    classes = list(eng.classes)
    from pipelines.stages import fingerprint

    inputs = {"video": fingerprint(Path(video))}
    for name, file in (("weights", "model.safetensors"), ("config", "config.yaml"), ("classes", "classes.json")):
        if (Path(checkpoint) / file).is_file():  # the config holds the input scale and normalization
            inputs[name] = fingerprint(Path(checkpoint) / file)
    res = SegmentVideoResult(str(out), str(Path(video).resolve()), str(Path(checkpoint).resolve()), classes,
                             list(size) if size else None, int(stride), eng.name, eng.device, stream.info.frames,
                             inputs=inputs, run_key=run_key)
    want = asdict(res)
    out.mkdir(parents=True, exist_ok=True)
    before = _check_meta(out, want, overwrite)
    start = dict(want)
    if before is not None:
        # resumed: until this run ends, the record keeps what the earlier run found (its frames, damage,
        # last frame; a stride's skipped frames are read from it), so an interrupted resume loses nothing
        for k in ("frames", "damaged", "missing_after", "last_frame", "complete", "warnings"):
            if k in before:
                start[k] = before[k]
    atomic_write_text(out / META, json.dumps(start, indent=2) + "\n")
    for folder in (out, out / "preview"):  # temp files of a run killed mid-write (never renamed into place)
        for stale in folder.glob(".[0-9]*.png.*.tmp"):
            stale.unlink(missing_ok=True)
    if overlay:  # a killed run's overlay (the name escaped: 'ov/*.mp4' matched other programs' temp files)
        for stale in Path(overlay).parent.glob(f".{glob.escape(Path(overlay).stem)}.*.tmp*"):
            stale.unlink(missing_ok=True)
    done = set()
    for p in out.glob("[0-9]*.png"):
        if not _FRAME_RE.match(p.name):  # frame names only: a user's 2.png is not this run's to judge or delete
            continue
        if _png_complete(p):
            done.add(int(p.name[:-4]))
        else:  # cut short (a crash before the write reached the disk): made again
            p.unlink()
            (out / "preview" / p.name).unlink(missing_ok=True)
    if previews:
        # the key to the previews' colours, every class of the checkpoint (not a frame: no NNNNNN name)
        from pipelines.report import legend_strip

        write_png(out / "preview" / "legend.png", legend_strip(max(256, 110 * len(classes)), classes, range(len(classes))))
        # finished frames without their preview (an earlier run without previews, or one killed
        for k in sorted(done):  # between a label PNG and its preview): drawn from the label PNG, not redone
            if not (out / "preview" / frame_name(k)).is_file():
                write_png(out / "preview" / frame_name(k), colorize(read_label_png(out / frame_name(k)), classes))
    wanted = lambda k: k % stride == 0  # noqa: E731
    skip = (lambda k: not wanted(k)) if overlay else (lambda k: k in done or not wanted(k))
    W, H = size if size else (stream.info.width, stream.info.height)
    ov = _Overlay(Path(overlay), (W, H), stream.info.fps / stride, stride) if overlay else None
    total = -(-stream.info.frames // stride) if stream.info.frames else None
    bar = tqdm(total=total, desc="segment-video", unit="frame", disable=not progress)
    pending: list[tuple[int, np.ndarray]] = []
    # one writer thread: PNG encoding and file writes overlap the next batch's decoding and inference,
    # in submission order (the overlay stays in frame order); at most WRITE_QUEUE batches wait for it
    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="segment-video-writer")
    jobs: deque[Future] = deque()
    failed = threading.Event()  # after a failed write, the queued ones are dropped: no holes to resume around

    def submit(fn, *args) -> None:
        jobs.append(writer.submit(fn, *args))
        while len(jobs) > WRITE_QUEUE or (jobs and jobs[0].done()):
            jobs.popleft().result()  # re-raises a failed write here

    def save(items, labs, new: bool = True) -> None:  # new=False: a resumed frame, for the overlay only
        if failed.is_set():
            return
        try:
            for (k, im), lab in zip(items, labs):
                if new:
                    write_label_frame(out, k, lab)
                if new and previews:
                    write_png(out / "preview" / frame_name(k), colorize(lab, classes))
                if ov is not None:
                    ov.write(k, im, lab, classes)
        except BaseException:
            failed.set()
            raise

    def flush():
        labs = eng.predict(np.stack([im for _, im in pending]))
        items = list(pending)
        pending.clear()
        submit(save, items, labs)
        res.written += len(items)
        bar.update(len(items))

    t0 = time.perf_counter()
    setup0 = getattr(eng, "setup_seconds", 0.0)
    ok = False
    off_size: list[int] = []
    try:
        for k, img in stream.frames(skip=skip):
            if not wanted(k):
                continue
            if limit is not None and res.written + len(pending) >= limit:
                break
            if img is not None and (img.shape[1], img.shape[0]) != (W, H):
                if not size:  # the stream changed resolution mid-way: to the header's size, reported
                    off_size.append(k)
                img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
            if k in done:
                res.resumed += 1
                bar.update(1)
                if ov is not None:
                    if pending:  # keep the overlay in frame order
                        flush()
                    submit(save, [(k, img)], [read_label_png(out / frame_name(k), len(classes))], False)
                continue
            pending.append((k, img))
            if len(pending) >= batch:
                flush()
        if pending:
            flush()
        while jobs:
            jobs.popleft().result()
        if stream.last_frame < 0 and limit != 0:  # not one frame read (grabbed or decoded); no overlay kept
            raise FormatError(f"{video}: no frame could be read (an empty or unreadable video stream; the header "
                              f"announces {stream.info.frames} frame(s)); expected a video with frames")
        ok = True
    finally:
        writer.shutdown(wait=True)  # frames already segmented are written even when interrupted
        bar.close()
        if ov is not None:
            ov.close(ok and limit is None)
    res.seconds = time.perf_counter() - t0
    res.setup_seconds = getattr(eng, "setup_seconds", 0.0) - setup0
    busy = res.seconds - res.setup_seconds
    res.fps = res.written / busy if busy > 0 and res.written else 0.0
    res.damaged, res.missing_after, res.last_frame = stream.damaged, stream.missing_after, stream.last_frame
    res.warnings = stream.problems()
    trained = trained_crop(Path(checkpoint))
    vw, vh = stream.info.width, stream.info.height
    aspect = vh / vw if vw and vh else H / W  # the video's own (a --size may stretch it; see below)
    if trained is not None and W != trained:  # the scale on the ground follows the width (hfov is horizontal)
        t_h = max(1, round(trained * aspect))
        res.warnings.append(f"{checkpoint} was trained on {trained} x {trained} px frames and segments {W} x {H} px "
                            f"ones here: {W} px across the same field of view is another scale on the ground than "
                            f"its training's {trained}; segment at {trained} px wide (segment-video --size "
                            f"{trained}x{t_h}; in swapf run, a camera.yaml of {trained} x {t_h} px with the same "
                            "hfov_deg)")
    if size and vw and vh and abs(vw / vh - W / H) > 0.02:  # as swapf run warns (a nadir camera's pixels are square)
        keep_w = trained if trained is not None else W  # the width the checkpoint was trained at, when known
        res.warnings.append(f"{video}: frames are {vw}x{vh} and --size {W}x{H} stretches them to another aspect ratio "
                            f"(one pixel no longer covers a square on the ground, which the camera model of swapf "
                            f"localize assumes); keep the video's aspect, e.g. --size {keep_w}x{max(1, round(keep_w * aspect))}")
    if off_size:
        res.warnings.append(f"{video}: {len(off_size)} frame(s) (first {off_size[0]}) are not the {W}x{H} of the "
                            "video's header and were resized to it (the stream changed resolution)")
    res.frames = sorted(int(p.name[:-4]) for p in out.glob("[0-9]*.png") if p.name[:-4].isdigit())
    res.complete = limit is None or res.written < limit
    atomic_write_text(out / META, json.dumps(asdict(res), indent=2) + "\n")
    return res


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, type=Path, help="seg checkpoint folder (e.g. checkpoints/<run>), or its model.safetensors")
    p.add_argument("--video", required=True, type=Path, help="flight video (mp4, avi, ... anything OpenCV reads)")
    p.add_argument("--out", required=True, type=out_path, help="label folder to write (000000.png ...)")
    p.add_argument("--stride", type=positive_int, default=1,
                   help="segment every N-th frame (default 1); swapf localize and swapf run treat the frames in "
                        "between as predict-only steps (segment.json records the stride)")
    p.add_argument("--size", default=None,
                   help="resize frames to WxH before inference; the label PNGs are WxH too, so the camera.yaml "
                        "given to swapf localize must say width W, height H (default: the video's size)")
    p.add_argument("--batch", type=positive_int, default=4, help="frames per inference batch (default 4)")
    p.add_argument("--backend", choices=["torch", "onnx"], default="torch",
                   help="inference backend (default torch: nothing written into the checkpoint; onnx is faster on CPU, "
                        "benchmarks/results/pipeline_segment_video.md, after a one-time export into CHECKPOINT/onnx/, "
                        "and is what swapf run uses by default)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto", help="default: CUDA when present")
    p.add_argument("--threads", type=positive_int, default=None, help="CPU threads for inference (default: the library's)")
    p.add_argument("--previews", action="store_true", help="also write colour previews in OUT/preview/ (NNNNNN.png, and legend.png: the key to their colours)")
    p.add_argument("--overlay", type=Path, default=None, help="write an overlay video (labels over frames) to this mp4")
    p.add_argument("--overwrite", action="store_true", help="delete an earlier segment-video run's frames in OUT (beside its segment.json) instead of "
                        "resuming; other NNNNNN.png files are never deleted")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    res = segment_video(args.checkpoint, args.video, args.out, args.stride, parse_size(args.size), args.batch,
                        args.backend, args.device, args.threads, args.previews, args.overlay, args.overwrite,
                        progress=not args.no_progress)
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"segment-video: {res.written} frame(s) segmented, {res.resumed} already done, {len(res.frames)} in {res.out} "
          f"({res.fps:.2f} frames/s, {res.backend} on {res.device}"
          + (f"; {res.setup_seconds:.1f} s exporting and starting the onnx graph, not counted" if res.setup_seconds >= 0.5 else "")
          + ")")
    return 0
