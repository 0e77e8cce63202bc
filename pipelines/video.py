"""Streamed video decoding with OpenCV: frames one at a time, damage reported, memory bounded.

:class:`VideoStream` decodes sequentially (never the whole video in memory). A frame that fails to
decode before the end the container announces is recorded in ``damaged`` and decoding goes on, so
the frames after a corrupt stretch are still processed; when decoding keeps failing (a truncated
file), the remaining announced frames are recorded in ``missing_after``. A file OpenCV cannot open
at all raises :class:`~localize.formats.FormatError` naming the file and the likely cause.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np

from localize.formats import FormatError, not_a_file


@dataclass
class VideoInfo:
    """What the container says: frame count (0 when unknown), fps, frame size in pixels."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int


def _open(path: Path):
    import cv2

    if not path.is_file():
        raise not_a_file(path, "video file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: video file is empty (0 bytes)")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FormatError(
            f"{path}: OpenCV cannot open this video (not a video, an unsupported codec, or a truncated file whose "
            "index is lost, e.g. an mp4 cut before its 'moov' atom); expected a video readable by OpenCV/FFmpeg")
    return cap


def probe_video(path: str | Path) -> VideoInfo:
    """Open ``path`` and read its header (frame count, fps, size) without decoding it."""
    import cv2

    p = Path(path)
    cap = _open(p)
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        return VideoInfo(p, max(n, 0), float(cap.get(cv2.CAP_PROP_FPS) or 0.0),
                         int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    finally:
        cap.release()


@dataclass
class VideoStream:
    """Iterate ``(index, rgb)`` over a video's frames, decoding one frame at a time.

    Parameters
    ----------
    path : video file
    max_failures : consecutive decode failures after which the rest of the video is given up
        (recorded in ``missing_after``)

    After iteration: ``decoded`` (frames read), ``damaged`` (indices that failed to decode but were
    followed by good frames), ``missing_after`` (first index never decoded when the stream ended
    before the announced frame count, else None), ``last_frame`` (the last index read, decoded or
    grabbed; -1 if none), ``info`` (the container's header).
    """

    path: str | Path
    max_failures: int = 50
    info: VideoInfo = field(init=False)
    decoded: int = field(init=False, default=0)
    damaged: list[int] = field(init=False, default_factory=list)
    missing_after: Optional[int] = field(init=False, default=None)
    last_frame: int = field(init=False, default=-1)
    beyond_announced: int = field(init=False, default=0)  # frames decoded after the announced count

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.info = probe_video(self.path)

    def frames(self, skip: Optional[Callable[[int], bool]] = None) -> Iterator[tuple[int, Optional[np.ndarray]]]:
        """Yield ``(index, rgb (H, W, 3) uint8)``; frames with ``skip(index)`` true are only grabbed (not
        decoded to RGB) and yield ``None``."""
        import cv2

        cap = _open(self.path)
        announced = self.info.frames
        k, fails, last_ok = 0, [], -1
        try:
            while True:  # past the announced count too: for some containers (MKV, WebM) it is an estimate
                if skip is not None and skip(k):
                    ok = cap.grab()
                    img = None
                else:
                    ok, bgr = cap.read()
                    img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if ok else None
                if not ok:
                    if not announced or k >= announced:  # unknown length, or past it: the first failure is the end
                        break
                    fails.append(k)
                    if len(fails) >= self.max_failures and fails[-self.max_failures] == k - self.max_failures + 1:
                        break
                    k += 1
                    continue
                self.decoded += 1
                last_ok = self.last_frame = k
                yield k, img
                k += 1
        finally:
            cap.release()
        self.damaged = [f for f in fails if f < last_ok]
        end = last_ok + 1
        if announced and end < announced:
            self.missing_after = end
        self.beyond_announced = max(0, end - announced) if announced else 0

    def problems(self) -> list[str]:
        """Human-readable warnings about damaged or missing frames (empty when the video was clean)."""
        out = []
        if self.damaged:
            d = self.damaged
            out.append(f"{self.path}: {len(d)} frame(s) could not be decoded and were skipped: "
                       f"{d[:10]}{' ...' if len(d) > 10 else ''}")
        if self.beyond_announced:
            out.append(f"{self.path}: the container announces {self.info.frames} frames but {self.beyond_announced} more "
                       "followed (its count is an estimate); all were processed")
        if self.missing_after is not None:
            out.append(f"{self.path}: decoding stopped at frame {self.missing_after} of the {self.info.frames} the "
                       f"container announces (truncated or corrupt): frames {self.missing_after}..{self.info.frames - 1} "
                       "are missing; the frames before were processed. If the damage is inside the file rather than "
                       "at its end, some decoders (e.g. FFmpeg on MJPEG in AVI) drop damaged frames without an error, "
                       "and the frame numbers after the damage, and so their telemetry rows, are then shifted")
        return out
