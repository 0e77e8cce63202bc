"""Streamed video decoding with OpenCV: frames one at a time, damage reported, memory bounded.

:class:`VideoStream` decodes sequentially (never the whole video in memory). Frames are numbered by
their timestamps at the container's frame rate (``round(t fps)``), so a frame the decoder drops after
damage, with or without an error, leaves its number unused instead of shifting every later frame onto
the wrong telemetry row; without usable timestamps they are counted. A frame that fails to decode
before the end the container announces is recorded in ``damaged`` and decoding goes on, so the frames
after a corrupt stretch are still processed; when decoding keeps failing (a truncated file), the
remaining announced frames are recorded in ``missing_after``. A file OpenCV cannot open at all raises
:class:`~localize.formats.FormatError` naming the file and the likely cause.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np

from localize.formats import FormatError, not_a_file, opencv_path


@dataclass
class VideoInfo:
    """What the container says: frame count (0 when unknown), fps, frame size in pixels (as decoded), and
    the rotation its metadata asks for (degrees; OpenCV applies it, as players do)."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int
    rotation: int = 0


#: file types FFmpeg would open as a one-frame video: refused as videos
STILL_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp", ".jp2")
#: ... and their first bytes (a still image under a video's name)
STILL_IMAGE_SIGNATURES = ((b"\x89PNG\r\n\x1a\n", "PNG"), (b"\xff\xd8\xff", "JPEG"), (b"II*\x00", "TIFF"),
                          (b"MM\x00*", "TIFF"), (b"BM", "BMP"), (b"\x00\x00\x00\x0cjP  ", "JPEG 2000"))


def quiet_ffmpeg() -> None:
    """FFmpeg's own log lines (``[mjpeg @ 0x...] overread 8``, ``error count: 68``) off, unless the user set
    ``OPENCV_FFMPEG_LOGLEVEL``: swapf reports what they mean (damaged frames, where decoding stopped) in its
    warnings, which those lines were mixed into. Read by OpenCV when it opens a video."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


def _open(path: Path):
    import cv2

    quiet_ffmpeg()
    if not path.is_file():
        raise not_a_file(path, "video file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: video file is empty (0 bytes)")
    if path.suffix.lower() in STILL_IMAGE_SUFFIXES:  # FFmpeg opens a still image as a video of one frame
        raise FormatError(f"{path}: a still image, expected a video (e.g. .mp4, .mov, .mkv, .avi)")
    if not os.access(path, os.R_OK):
        raise FormatError(f"{path}: video file not readable (permission denied)")
    with open(path, "rb") as fh:
        head = fh.read(12)
    kind = next((k for sig, k in STILL_IMAGE_SIGNATURES if head.startswith(sig)), None)
    if kind is None and head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        kind = "WebP"
    if kind:  # by its content, whatever its name says (a PNG renamed .mp4 ran as a one-frame flight)
        raise FormatError(f"{path}: a still image ({kind}), expected a video (e.g. .mp4, .mov, .mkv, .avi)")
    name = opencv_path(path, "video")
    cap = cv2.VideoCapture(name, cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        cap = cv2.VideoCapture(name)
    if not cap.isOpened():
        raise FormatError(
            f"{path}: OpenCV cannot open this video (not a video, an unsupported codec, or a truncated file whose "
            "index is lost, e.g. an mp4 cut before its 'moov' atom: a recording stopped by a power loss; tools such "
            "as untrunc rebuild that index from a healthy file of the same camera); expected a video readable by "
            "OpenCV/FFmpeg")
    return cap


def probe_video(path: str | Path) -> VideoInfo:
    """Open ``path`` and read its header (frame count, fps, size) without decoding it."""
    import cv2

    p = Path(path)
    cap = _open(p)
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        rot = int(cap.get(cv2.CAP_PROP_ORIENTATION_META) or 0) % 360 if cap.get(cv2.CAP_PROP_ORIENTATION_AUTO) else 0
        return VideoInfo(p, max(n, 0), float(cap.get(cv2.CAP_PROP_FPS) or 0.0),
                         int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)), rot)
    finally:
        cap.release()


def _gray(rgb: np.ndarray, tol: int = 8) -> Optional[bool]:
    """Whether every channel of ``rgb`` (every 4th pixel) is within ``tol`` of the others: a gray frame
    through YUV and back differs by the decoder's rounding (2-3 levels), a colour frame by far more.
    None for a nearly uniform frame (a fade from black, a blank): it says nothing either way."""
    sub = rgb[::4, ::4].astype(np.int16)
    if float(sub.std()) < 4.0:
        return None
    return bool(np.abs(sub[..., 0] - sub[..., 1]).max() <= tol and np.abs(sub[..., 1] - sub[..., 2]).max() <= tol)


#: consecutive failed frames after which a video is given up when no max_failures is set (an hour at 30 frames/s:
#: a damaged stretch longer than that is the end of the readable video, whatever the header announced)
MAX_FAILURE_STREAK = 100_000


@dataclass
class VideoStream:
    """Iterate ``(index, rgb)`` over a video's frames, decoding one frame at a time.

    Parameters
    ----------
    path : video file
    max_failures : consecutive decode failures after which the rest of the video is given up
        (recorded in ``missing_after``); None (the default): :data:`MAX_FAILURE_STREAK`, reading on
        towards the announced frame count (at most one frame a byte of the file), so that frames
        decodable after a long damaged stretch are still processed (a failed read at the end of the
        file is fast, so a truncated file costs little)

    After iteration: ``decoded`` (frames read), ``damaged`` (indices that failed to decode, or that the
    timestamps skipped, but were followed by good frames), ``missing_after`` (first index never decoded
    when the stream ended before the announced frame count, else None), ``last_frame`` (the last index
    read, decoded or grabbed; -1 if none), ``by_timestamp`` (whether the indices came from the frames'
    timestamps), ``info`` (the container's header).
    """

    path: str | Path
    max_failures: Optional[int] = None
    info: VideoInfo = field(init=False)
    decoded: int = field(init=False, default=0)
    damaged: list[int] = field(init=False, default_factory=list)
    missing_after: Optional[int] = field(init=False, default=None)
    last_frame: int = field(init=False, default=-1)
    beyond_announced: int = field(init=False, default=0)  # frames decoded after the announced count
    by_timestamp: bool = field(init=False, default=False)
    repeated: list[int] = field(init=False, default_factory=list)  # numbers a later frame's timestamp gave again
    #: frames whose own timestamp was unusable (missing, negative, or far past the video's length), numbered
    #: after the frame before them (their numbers)
    untimed: list[int] = field(init=False, default_factory=list)
    #: whether the first decoded frames with content (up to 3) have equal channels (within the decoder's rounding):
    #: a grayscale video, which OpenCV decodes to three channels (None before any frame was decoded to RGB)
    grayscale: Optional[bool] = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.info = probe_video(self.path)
        self.stamp_step: Optional[float] = None  # the first frames' median timestamp step, in frames at fps

    def _stamps_follow_fps(self, n: int = 8) -> bool:
        """Whether the first ``n`` frames' timestamps step by one frame at the container's fps (median within
        25 %): a container whose fps field disagrees with its timestamps (or has none) is numbered by count."""
        import cv2

        fps = self.info.fps
        if not fps > 0:
            return False
        cap = _open(self.path)
        try:
            stamps = []
            for _ in range(n):
                if not cap.grab():
                    break
                stamps.append(cap.get(cv2.CAP_PROP_POS_MSEC))
        finally:
            cap.release()
        steps = np.diff(np.asarray(stamps, float)) * fps / 1000.0
        if steps.size == 0 or not np.all(np.isfinite(steps)):
            return steps.size == 0  # one frame: nothing to disagree with
        self.stamp_step = float(np.median(steps))
        return 0.75 <= self.stamp_step <= 1.25

    def frames(self, skip: Optional[Callable[[int], bool]] = None) -> Iterator[tuple[int, Optional[np.ndarray]]]:
        """Yield ``(index, rgb (H, W, 3) uint8)``; frames with ``skip(index)`` true are only grabbed (not
        decoded to RGB) and yield ``None``."""
        import cv2

        cap = _open(self.path)
        # a frame takes at least a byte of the file: a header announcing more frames is wrong (a 28 KB file
        # claiming 2.5e10 frames was read on, failure after failure, until memory ran out)
        size = os.path.getsize(self.path)
        announced = min(self.info.frames, size) if self.info.frames else 0
        fps = self.info.fps
        self.by_timestamp = self._stamps_follow_fps()
        k, fails, last_ok, streak = 0, [], -1, 0  # k: frames read or failed so far (the number by count)
        seen: set[int] = set()
        self.repeated, self.untimed = [], []
        # a timestamp this far past the last good frame, or past the announced length by this much, is a
        # damaged one (a corrupt packet's, a stream discontinuity's), not a stretch of dropped frames
        max_jump = int(600 * fps) if fps > 0 else 10**6
        max_idx = int(1.1 * announced) + 100 if announced else size
        # the first good frame's timestamp number minus its count when that is negative, else 0: OpenCV's
        # timestamps count from the stream's start, so frames the decoder dropped before the first good one
        # are numbers no frame took (damaged), not a shift of every later frame onto earlier telemetry rows
        offset: Optional[int] = None
        checked = 0  # frames checked for equal channels
        self.grayscale = None
        try:
            while True:  # past the announced count too: for some containers (MKV, WebM) it is an estimate
                ok = cap.grab()  # demux and decode (FFmpeg); retrieve() only converts the frame to BGR
                idx = k
                if ok and self.by_timestamp:
                    t_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                    n_ts = int(round(t_ms * fps / 1000.0)) if math.isfinite(t_ms) and t_ms >= 0 else None
                    if n_ts is not None and offset is None:
                        offset = min(0, n_ts - k)
                    cand = None if n_ts is None else n_ts - offset
                    if cand is None or cand - last_ok > max_jump or cand > max_idx:
                        # this frame's timestamp is unusable: the frame after the last good one (the numbers
                        # stay the timestamps' for the frames around it)
                        idx = last_ok + 1 if last_ok >= 0 else k
                        self.untimed.append(idx)
                    else:
                        idx = cand
                if ok and (idx < 0 or idx in seen):  # a number already taken: a repeat after damage, or a
                    self.repeated.append(idx)          # variable frame rate faster than the container's
                    k += 1
                    continue
                img = None
                if ok and (skip is None or not skip(idx)):
                    ok, bgr = cap.retrieve()
                    img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if ok else None
                    if img is not None and checked < 3:
                        equal = _gray(img)
                        if equal is not None:  # the first 3 frames with content decide
                            checked += 1
                            self.grayscale = equal if self.grayscale is None else (self.grayscale and equal)
                if not ok:
                    if not announced or max(k, last_ok + 1) >= announced:  # unknown length, or past it: the end
                        break
                    fails.append(k)
                    streak += 1
                    if streak >= (self.max_failures if self.max_failures is not None else MAX_FAILURE_STREAK):
                        break
                    k += 1
                    continue
                streak = 0
                self.decoded += 1
                seen.add(idx)
                last_ok = self.last_frame = max(last_ok, idx)
                yield idx, img
                k += 1
        finally:
            cap.release()
        if self.by_timestamp and offset is not None:  # the numbers no good frame took, before the last one
            taken = np.fromiter(seen, np.int64, len(seen))
            self.damaged = np.setdiff1d(np.arange(max(last_ok, 0), dtype=np.int64), taken).tolist()
        else:
            self.damaged = [f for f in fails if f < last_ok]
        end = last_ok + 1
        if announced and end < announced:
            self.missing_after = end
        self.beyond_announced = max(0, end - announced) if announced else 0

    def problems(self) -> list[str]:
        """Human-readable warnings about damaged or missing frames (empty when the video was clean)."""
        out = []
        if self.grayscale:
            out.append(f"{self.path}: the frames are grayscale (their three channels agree): a segmenter trained on "
                       "colour frames (as swapf's are) labels them worse")
        if self.info.rotation:
            out.append(f"{self.path}: the container asks for a rotation of {self.info.rotation} deg; the frames are "
                       f"decoded rotated, as players show them ({self.info.width}x{self.info.height}): the image's up "
                       "must be the telemetry's forward as shown")
        if self.damaged:
            d = self.damaged
            out.append(f"{self.path}: {len(d)} frame(s) could not be decoded (or the decoder dropped them: their "
                       f"timestamps are missing) and were skipped: {d[:10]}{' ...' if len(d) > 10 else ''}")
        if self.stamp_step is not None and not self.by_timestamp:
            out.append(f"{self.path}: its timestamps step by {self.stamp_step:.3g} frames at the {self.info.fps:g} "
                       "frames/s the container announces, not by 1: the frames are numbered by count (a frame the "
                       "decoder drops after damage then shifts the numbers after it)")
        if self.untimed:
            u = self.untimed
            out.append(f"{self.path}: {len(u)} frame(s) had no usable timestamp (missing, negative or far past the "
                       f"video's length) and were numbered after the frame before them: {u[:10]}"
                       f"{' ...' if len(u) > 10 else ''}")
        if self.repeated:
            r = self.repeated
            out.append(f"{self.path}: {len(r)} frame(s) had the timestamp of an earlier frame (at the container's "
                       f"{self.info.fps:g} frames/s) and were dropped: {r[:10]}{' ...' if len(r) > 10 else ''}; "
                       "a repeat after damage, or a variable frame rate (re-encode such a video at a constant rate, "
                       "e.g. ffmpeg -i in.mp4 -fps_mode cfr -r FPS out.mp4, to pair its frames with telemetry rows)")
        if self.beyond_announced:
            out.append(f"{self.path}: the container announces {self.info.frames} frames but {self.beyond_announced} more "
                       "followed (its count is an estimate); all were processed")
        if self.missing_after is not None:
            out.append(f"{self.path}: decoding stopped at frame {self.missing_after} of the {self.info.frames} the "
                       f"container announces (truncated or corrupt): frames {self.missing_after}..{self.info.frames - 1} "
                       "are missing; the frames before were processed"
                       + ("" if self.by_timestamp else
                          ". Its frames are numbered by count (their timestamps do not step by one frame at the "
                          "announced rate): where the damage is inside the file, frames the decoder dropped without "
                          "an error shift the numbers after them, and so their telemetry rows"))
        return out


class VideoFileWriter:
    """An mp4v video written under a temporary name beside ``path`` and renamed on ``close(True)``, after
    checking that it reads back whole: OpenCV's writer reports no write error, so a full disk left a
    truncated, unplayable file in place, with a success message. ``close(False)`` removes it."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float, pad_odd: bool = False):
        """``size`` (width, height). mp4v holds even sizes only (OpenCV crops an odd one silently: a 97 x 61
        flight video came out 96 x 60, off its label frames' grid): an odd size is an error, or with
        ``pad_odd`` (an overlay, a picture only) each frame gets one more column / row, copied from its edge."""
        import cv2

        w, h = (int(v) for v in size)
        self.pad = (w % 2, h % 2) if pad_odd else (0, 0)
        if (w % 2 or h % 2) and not pad_odd:
            raise ValueError(f"{path}: a {w} x {h} video: mp4v needs an even width and height (OpenCV would crop it "
                             f"to {w - w % 2} x {h - h % 2}); expected an even size, or no video")
        size = (w + self.pad[0], h + self.pad[1])
        self.path = Path(path)
        opencv_path(self.path, "video")  # before its folder is made
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.stem}.", suffix=".tmp" + self.path.suffix)
        os.close(fd)
        self.tmp = Path(tmp)
        self.frames = 0
        quiet_ffmpeg()
        self.w = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps or 10.0), size)
        if not self.w.isOpened():
            self.tmp.unlink(missing_ok=True)
            raise OSError(f"{self.path}: OpenCV cannot open an mp4v video writer")

    def write(self, bgr: np.ndarray) -> None:
        """One frame, (H, W, 3) uint8 BGR (OpenCV's order)."""
        if any(self.pad):
            import cv2

            bgr = cv2.copyMakeBorder(np.ascontiguousarray(bgr), 0, self.pad[1], 0, self.pad[0], cv2.BORDER_REPLICATE)
        self.w.write(np.ascontiguousarray(bgr))
        self.frames += 1

    def close(self, ok: bool) -> None:
        import cv2

        self.w.release()
        if not ok:
            self.tmp.unlink(missing_ok=True)
            return
        cap = cv2.VideoCapture(str(self.tmp))
        try:
            got = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
        finally:
            cap.release()
        if got < self.frames:
            size = self.tmp.stat().st_size if self.tmp.exists() else 0
            self.tmp.unlink(missing_ok=True)
            raise OSError(f"{self.path}: the video did not write whole ({got} of {self.frames} frames read back from "
                          f"{size} bytes; a full disk or a file-size limit?)")
        from localize.formats import _umask

        os.chmod(self.tmp, 0o666 & ~_umask())  # mkstemp makes it private
        os.replace(self.tmp, self.path)
