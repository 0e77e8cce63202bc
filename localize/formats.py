"""The file formats of swapf: one reader and one writer per file kind.

This module is the contract described in the README ("File formats and conventions"). Readers
validate and raise :class:`FormatError` naming the file, the row or field, and what was expected.
Writers write to a temporary file in the same folder, then rename, so no half-written file is left.

Coordinates: x = map column * m/px (right), y = map row * m/px (down), metres from the map's
top-left corner; yaw in radians, 0 = UAV image up points to map up, positive clockwise.
"""

from __future__ import annotations

import csv
import io
import json
import math
import numbers
import os
import re
import sys
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np
import yaml

from localize.schema import safe_load, yaml_problem
from localize.taxonomy import IGNORE

PathLike = str | os.PathLike


class FormatError(ValueError):
    """A file does not follow the swapf formats. The message names the file, field and expectation."""


# --------------------------------------------------------------------------- atomic writes
def not_a_file(p: Path, what: str) -> FormatError:
    """The error for an input path that is not a file: a folder, or nothing."""
    return FormatError(f"{p}: {what} " + ("is a folder, expected a file" if p.is_dir() else "not found"))


def _stage_file(path: PathLike, write) -> str:
    """``write(fh)`` into a temporary file beside ``path``, flushed to disk with normal permissions; returns its
    name (the caller renames it into place). A failure removes it; an OSError without a file name (a full disk
    says '[Errno 28] No space left on device' alone) is raised again naming ``path``."""
    path = Path(path)
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, expected the path of a file to write")
    check_out_dir(path.parent, f"the folder of {path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())  # on disk before the rename makes it visible: a crash leaves no empty file
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file normal permissions
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError) and e.filename is None and e.errno is not None:
            raise type(e)(e.errno, e.strerror, str(path)) from e
        raise
    return tmp


def _atomic_write(path: PathLike, write) -> None:
    tmp = _stage_file(path, write)
    try:
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: the process's umask, read once at import: reading it means setting it, and a file another thread (the
#: segment-video writer) created while it was 0 would be world-writable
_UMASK = _read_umask()


def _umask() -> int:
    return _UMASK


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    _atomic_write(path, lambda fh: fh.write(data))


def json_text(obj, indent: int = 2) -> str:
    """Strict JSON of ``obj``: NaN and infinite floats (numpy's too) as null, which JSON has, instead of
    Python's NaN / Infinity tokens, which other tools' parsers refuse."""
    import json

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.ndarray):
            return clean(v.tolist())
        if isinstance(v, (np.bool_,)):
            return bool(v)
        if isinstance(v, (np.integer,)):
            return int(v)
        if isinstance(v, (float, np.floating)):
            return float(v) if math.isfinite(v) else None
        return v

    return json.dumps(clean(obj), indent=indent, allow_nan=False)


def atomic_write_text(path: PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def encode_png(image: np.ndarray) -> bytes:
    """The PNG bytes of a uint8 image (H, W) or RGB (H, W, 3)."""
    import cv2

    img = np.ascontiguousarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def write_png(path: PathLike, image: np.ndarray) -> None:
    """Write a uint8 image (H, W) or RGB (H, W, 3) as PNG, atomically."""
    try:
        data = encode_png(image)
    except OSError as e:
        raise OSError(f"{path}: {e}") from None
    atomic_write_bytes(path, data)


def check_out_dir(out: Path, flag: str = "--out") -> None:
    """Fail before any long work when ``out`` cannot become an output folder (a file is in the way)."""
    p = Path(out)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                where = "is" if q == p else f"is inside {q}, which is"
                raise FormatError(f"{p}: {flag} {where} a file, expected a folder (or a path where one can be made)")
            return


def check_writable(out: PathLike, flag: str = "--out") -> None:
    """Fail before any long work when no file can be written in the folder ``out`` (or, when it does not
    exist yet, in the nearest folder above it that does, where it would be made): a read-only folder was
    found only when the first output was written, after all the work. Also checks no file is in the way."""
    p = Path(out)
    check_out_dir(p, flag)
    q = next((a for a in (p, *p.parents) if a.exists()), None)
    if q is None:
        return
    try:
        fd, probe = tempfile.mkstemp(dir=q, prefix=".swapf-write-check-")
    except OSError as e:
        raise FormatError(f"{p}: {flag}: cannot write in {q} ({e.strerror or e}); expected a folder this user "
                          "can write in") from None
    os.close(fd)
    os.unlink(probe)


def make_out_dir(out: PathLike, flag: str = "--out") -> Optional[Path]:
    """Make the output folder ``out`` before a long run: one that cannot be made (no permission, a read-only
    disk, a file in the way) is a clear error now, not after the run. Returns the topmost folder this call
    made (None when ``out`` existed), for :func:`remove_made_dir` when the run then fails."""
    p = Path(out)
    check_out_dir(p, flag)
    missing = [q for q in (p, *p.parents) if not q.exists()]
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FormatError(f"{out}: cannot create the output folder ({e.strerror or e}); expected a writable "
                          "place for the outputs") from None
    try:
        check_writable(p, flag)  # an existing folder may be read-only
    except FormatError:
        remove_made_dir(missing[-1] if missing else None)
        raise
    return missing[-1] if missing else None


def remove_made_dir(created: Optional[Path]) -> None:
    """Remove a folder :func:`make_out_dir` made, if its run failed before any file reached it."""
    if created is not None and created.is_dir() and not any(f.is_file() for f in created.rglob("*")):
        import shutil

        shutil.rmtree(created, ignore_errors=True)


def _newest_mtime(folder: Path) -> float:
    """The latest modification time in a folder's tree: a folder's own changes only when its own entries
    do, so a live run writing into a subfolder (frames into rgb/) would look idle."""
    newest = folder.stat().st_mtime
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            try:
                newest = max(newest, os.lstat(os.path.join(root, name)).st_mtime)
            except FileNotFoundError:
                pass
    return newest


#: the folders write_staged put into an output folder (a JSON list of names): only those, or empty ones, are
#: replaced or removed whole by a later write (a user's own images/ under --out was deleted: security review)
STAGED_MANIFEST = ".swapf-outputs.json"


def _staged_folders(out: Path) -> set:
    try:
        names = json.loads((out / STAGED_MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    return {n for n in names if isinstance(n, str)} if isinstance(names, list) else set()


def _check_replaceable(out: Path, names, ours: set) -> None:
    """Refuse to remove a folder of ``out`` that swapf did not put there and that holds files."""
    for name in names:
        d = out / name
        if name not in ours and d.is_dir() and not d.is_symlink() and any(d.iterdir()):
            raise FormatError(f"{d}: a folder this command writes, but not one an earlier swapf run wrote here (not "
                              f"listed in {out / STAGED_MANIFEST}), so it is not replaced; move it away, or choose "
                              "another output folder")


def write_staged(out: Path, write, stale: Sequence[str] = (), markers: Sequence[str] = ()):
    """``write(scratch)`` into a scratch folder inside ``out``, then move every file or folder it wrote into
    ``out`` (a folder replaces the earlier one whole: no earlier file stays beside the new ones), and
    remove the ``stale`` names it did not write, an earlier run's that would pass for this one's. A write
    that fails (or is interrupted) leaves ``out`` as it was. Returns what ``write`` returns. Scratch
    folders over an hour old, a killed run's (SIGKILL, power loss), are removed first. A folder is
    replaced or removed only when an earlier write put it there (:data:`STAGED_MANIFEST`) or it is empty:
    else a :class:`FormatError`, before anything is written. ``markers``: files that mark ``out`` as an
    earlier swapf run's from before the manifest existed (all present, no manifest): its folders count as
    swapf's."""
    import shutil
    import time

    ours = _staged_folders(out)
    if markers and not (out / STAGED_MANIFEST).exists() and all((out / m).is_file() for m in markers):
        ours = {p.name for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")}  # an older version's
    _check_replaceable(out, stale, ours)
    for old in out.glob(".staged-*"):
        try:
            if old.is_dir() and time.time() - _newest_mtime(old) > 3600.0:
                shutil.rmtree(old, ignore_errors=True)
        except FileNotFoundError:  # another run removed it
            pass
    stage = Path(tempfile.mkdtemp(prefix=".staged-", dir=out))
    try:
        result = write(stage)
        names = {f.name for f in stage.iterdir()}
        _check_replaceable(out, names, ours)  # before anything is moved or removed
        new_folders = {n for n in names if (stage / n).is_dir()}
        if new_folders - ours:  # listed before they are moved in: a run killed after the moves is still ours next time
            atomic_write_text(out / STAGED_MANIFEST, json.dumps(sorted(ours | new_folders)) + "\n")

        def remove(path: Path) -> None:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)

        for name in stale:
            if name not in names:
                remove(out / name)
        for name in sorted(names):
            if (stage / name).is_dir():
                remove(out / name)  # os.replace cannot put a folder over a non-empty one
            os.replace(stage / name, out / name)
        folders = sorted((ours - set(stale)) | {n for n in names if (out / n).is_dir()})
        if folders or ours:
            atomic_write_text(out / STAGED_MANIFEST, json.dumps(folders) + "\n")
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return result


def read_image_rgb(path: PathLike) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB; clear error for a missing or corrupt file.

    The pixels as stored: an EXIF orientation tag is not applied, as for masks, label PNGs and
    GeoTIFFs, so that an image and its mask always share one pixel grid. A 16-bit image gives OpenCV's top
    8 bits (exact for RGB masks; training and segment-map read deep images through
    :func:`stretch_to_uint8` instead).
    """
    import cv2

    return cv2.cvtColor(decode_image_file(path, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION), cv2.COLOR_BGR2RGB)


def stretch_to_uint8(arr: np.ndarray, path: PathLike, lo_pct: float = 0.5, hi_pct: float = 99.5,
                     valid: Optional[np.ndarray] = None, note: bool = True) -> np.ndarray:
    """(H, W, 3) RGB of any integer or float dtype -> uint8 by one linear stretch for all bands.

    Satellite GeoTIFFs are often 16-bit with 11-12 significant bits (or scaled reflectances), so a fixed
    ``/ 257`` leaves them nearly black and unlike the 8-bit imagery a segmenter is trained on. The
    ``lo_pct`` and ``hi_pct`` percentiles, pooled over the three bands (colour balance kept), map to 0
    and 255, as GIS viewers' default display stretch; ``valid`` (H, W) bool leaves nodata pixels out of
    the percentiles. uint8 input is returned unchanged. ``note``: say so on stderr (segment-map's one image;
    training reads many and says it once).
    """
    if arr.dtype == np.uint8:
        return arr
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise FormatError(f"{path}: image bands have dtype {arr.dtype}, expected integer or float RGB")
    step = max(1, int(np.sqrt(arr.shape[0] * arr.shape[1] / 1e6)))  # ~1 M pixels are plenty for percentiles
    sample = arr[::step, ::step].astype(np.float64)
    sample = (sample[valid[::step, ::step]] if valid is not None else sample).ravel()
    sample = sample[np.isfinite(sample)]
    if sample.size == 0:
        raise FormatError(f"{path}: image has no finite pixel values")
    lo, hi = np.percentile(sample, [lo_pct, hi_pct])
    if not hi > lo:
        lo, hi = float(sample.min()), float(sample.max())
    if not hi > lo:
        hi = lo + 1.0
    out = np.empty(arr.shape, np.uint8)
    scale = np.float32(255.0 / (hi - lo))
    rows = max(1, (1 << 22) // max(1, arr[0].size))  # in strips of ~4 M values: float temporaries stay small
    for r in range(0, arr.shape[0], rows):
        f = np.nan_to_num(arr[r:r + rows].astype(np.float32), nan=lo)
        f -= np.float32(lo)
        f *= scale
        np.clip(f, 0, 255, out=f)
        out[r:r + rows] = np.rint(f)
    if note:
        print(f"note: {path}: {arr.dtype} bands stretched to 8 bits ({lo:g} -> 0, {hi:g} -> 255: "
              f"the {lo_pct:g}th and {hi_pct:g}th percentiles)", file=sys.stderr)
    return out


def opencv_path(path: PathLike, what: str = "file") -> str:
    """``path`` as OpenCV's video reader and writer take it; a clear error for one that is not valid UTF-8
    (bytes the file system's encoding cannot decode: OpenCV's binding crashes the process on those)."""
    s = str(path)
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        raise FormatError(f"{s.encode('utf-8', 'backslashreplace').decode()}: the {what}'s path is not valid UTF-8 "
                          "(bytes the file system's encoding cannot decode), which OpenCV cannot open; rename the "
                          "file or its folder") from None
    return s


def decode_image_file(path: PathLike, flags: int) -> np.ndarray:
    """An image file decoded by OpenCV with ``flags`` (BGR), with clear errors for a missing, empty,
    truncated (JPEG), oversized or undecodable file."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, "image file")
    raw = p.read_bytes()
    if not raw:  # OpenCV asserts on an empty buffer (a traceback, not an error)
        raise FormatError(f"{p}: empty file (0 bytes); expected an image")
    if raw[:2] == b"\xff\xd8" and not _jpeg_complete(raw):
        raise FormatError(f"{p}: truncated JPEG (no end-of-image marker after its last scan); expected a complete "
                          "image file (OpenCV would fill the missing part with grey)")
    try:
        img = cv2.imdecode(np.frombuffer(raw, np.uint8), flags)
    except cv2.error as e:
        raise _too_large(p, "image", e) from None
    if img is None:
        raise FormatError(f"{p}: cannot decode image (corrupt or not an image)")
    return img


def _jpeg_complete(b: bytes) -> bool:
    """Whether a JPEG's last scan (SOS, FF DA) is followed by its end-of-image marker (FF D9). In the
    entropy-coded data an FF byte is always stuffed (FF 00), so both appear only as markers; an
    embedded EXIF thumbnail's own EOI comes before the main image's scans."""
    return b.rfind(b"\xff\xd9") > b.rfind(b"\xff\xda")


def _png_grey_bits(p: Path) -> Optional[int]:
    """The bit depth of a greyscale PNG (from its IHDR chunk), None for another file or colour type."""
    with open(p, "rb") as fh:
        head = fh.read(26)
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR" or head[25] != 0:
        return None
    return head[24]


def max_image_pixels() -> int:
    """The most pixels an image or map may have: OpenCV's limit (2^30, or ``OPENCV_IO_MAX_IMAGE_PIXELS``),
    applied to GeoTIFFs too, which rasterio reads without one (a 1.8 MB sparse GeoTIFF asked for 37 GB)."""
    try:
        return max(1, int(os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS", 2**30)))
    except ValueError:
        return 2**30


def check_image_pixels(p: Path, width: int, height: int, what: str) -> None:
    """A clear error, before reading, for an image larger than :func:`max_image_pixels`."""
    if width * height > max_image_pixels():
        raise FormatError(f"{p}: {what} of {width} x {height} pixels is too large to read (more than "
                          f"{max_image_pixels():,} pixels; OPENCV_IO_MAX_IMAGE_PIXELS raises the limit); expected a "
                          "smaller image, or tiles of it")


def _too_large(p: Path, what: str, e: Exception) -> FormatError:
    return FormatError(f"{p}: {what} too large to decode ({' '.join(str(e).split())[:160]}); expected an image under "
                       "OpenCV's limit of 2^30 pixels (OPENCV_IO_MAX_IMAGE_PIXELS raises it), or a GeoTIFF")


def read_label_png(path: PathLike, n_classes: Optional[int] = None, what: str = "label image",
                   values: str = "class-id") -> np.ndarray:
    """Read a single-channel uint8 PNG of class ids; values must be < n_classes or 255. A greyscale PNG of
    1, 2 or 4 bits (binary masks are often saved so) gives its ids as stored (OpenCV scales them to 0-255).
    ``values``: what errors call the pixel values (e.g. "building-height (m)")."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, what)
    # the bytes read by Python, decoded by OpenCV: cv2.imread crashes the process on a path that is not valid
    # UTF-8 (a folder from an old USB stick or a zip file) and fails on non-ASCII paths on Windows
    try:
        raw = p.read_bytes()
    except PermissionError:
        raise FormatError(f"{p}: {what} not readable (permission denied)") from None
    img = None
    if raw:  # OpenCV asserts on an empty buffer
        try:
            img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as e:
            raise _too_large(p, what, e) from None
    if img is None:
        raise FormatError(f"{p}: cannot decode {what} (corrupt or not an image)")
    bits = _png_grey_bits(p) if img.ndim == 2 and img.dtype == np.uint8 else None
    if bits is not None and bits < 8:
        step = 255 // (2 ** bits - 1)  # 1 bit: 0/255, 2 bits: x 85, 4 bits: x 17
        if np.any(img % step):
            raise FormatError(f"{p}: {bits}-bit greyscale {what} decoded to values that are not multiples of {step}; "
                              f"expected an 8-bit single-channel {values} PNG")
        img = img // step
    stored = None  # the file's own channels and mode (OpenCV decodes greyscale + alpha as 4 channels)
    if img.ndim != 2:
        from PIL import Image

        try:
            with Image.open(p) as im:  # a palette PNG (VOC style): OpenCV expands it to colours, PIL keeps the ids
                if im.mode == "P":
                    img = np.array(im)
                stored = f"{len(im.getbands())} channels ({im.mode})"
        except Image.DecompressionBombError as e:
            raise _too_large(p, what, e) from None
        except OSError:  # a format PIL does not read: OpenCV's count
            pass
    if img.ndim != 2:
        raise FormatError(f"{p}: {what} has {stored or f'{img.shape[2]} channels'}, expected a single-channel {values} PNG")
    if img.dtype != np.uint8:
        raise FormatError(f"{p}: {what} has dtype {img.dtype}, expected uint8 {values} values")
    if n_classes is not None:
        bad = (img >= n_classes) & (img != IGNORE)
        if bad.any():
            vals = sorted(set(np.unique(img[bad]).tolist()))[:8]
            raise FormatError(f"{p}: {what} holds class id(s) {vals}, expected 0..{n_classes - 1} or {IGNORE} (ignore)")
    return img


# --------------------------------------------------------------------------- semantic map
@dataclass
class SemanticMap:
    """A semantic satellite map: class ids per pixel plus its scale and class names.

    labels : (H, W) uint8, class ids (index into ``classes``), 255 = unknown
    meters_per_pixel : ground sampling distance, m/px
    classes : class names, index = pixel value
    crs, geotransform : optional georeference (GDAL-style 6-tuple: x0, dx, rx, y0, ry, dy)
    """

    labels: np.ndarray
    meters_per_pixel: float
    classes: tuple[str, ...]
    crs: Optional[str] = None
    geotransform: Optional[tuple[float, ...]] = None

    def __post_init__(self) -> None:
        """A map built in Python is checked as a read one is: (H, W) uint8 ids below the class count or 255
        (a float or out-of-range map would index the distance planes wrongly, silently)."""
        lab = self.labels
        if not isinstance(lab, np.ndarray) or lab.ndim != 2 or lab.dtype != np.uint8:
            raise ValueError(f"SemanticMap.labels: got {type(lab).__name__} {getattr(lab, 'dtype', '')} of shape "
                             f"{getattr(lab, 'shape', '?')}, expected an (H, W) uint8 array of class ids")
        self.classes = _check_class_names("SemanticMap", "classes", self.classes)
        mpp = self.meters_per_pixel
        if isinstance(mpp, bool) or not isinstance(mpp, numbers.Real) or not (mpp > 0 and math.isfinite(mpp)):
            raise ValueError(f"SemanticMap.meters_per_pixel: got {mpp!r}, expected a positive number")
        top = int(lab.max()) if lab.size else 0
        if top == IGNORE:  # the largest id below the unknown value (a second pass only when 255 occurs)
            top = int(np.max(lab, initial=0, where=lab != IGNORE))
        if top >= len(self.classes):
            raise ValueError(f"SemanticMap.labels: holds class id {top}, expected 0..{len(self.classes) - 1} or "
                             f"{IGNORE} (unknown) for classes {list(self.classes)}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.labels.shape  # type: ignore[return-value]

    @property
    def extent_m(self) -> tuple[float, float]:
        """(width, height) in metres."""
        h, w = self.labels.shape
        return w * self.meters_per_pixel, h * self.meters_per_pixel

    def pixel_to_geo(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional pixel coordinates (col, row) -> CRS coordinates through the geotransform."""
        if self.geotransform is None:
            raise ValueError("map is not georeferenced (no geotransform)")
        x0, dx, rx, y0, ry, dy = self.geotransform
        return x0 + col * dx + row * rx, y0 + col * ry + row * dy


def sidecar_path(path: PathLike) -> Path:
    return Path(path).with_suffix(".yaml")


def read_map(path: PathLike) -> SemanticMap:
    """Read ``NAME.png`` + ``NAME.yaml`` (or a GeoTIFF, which keeps its georeference)."""
    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, "map file")
    side = sidecar_path(p)
    if p.suffix.lower() in (".tif", ".tiff"):
        return _read_geotiff_map(p, side)
    if not side.is_file():
        raise FormatError(f"{p}: missing sidecar {side} (expected meters_per_pixel and classes)")
    meta = _read_sidecar(side)
    labels = read_label_png(p, len(meta["classes"]), what="map")
    if meta.get("crs") and meta.get("geotransform"):
        _check_scale(side, meta["meters_per_pixel"], meta["crs"], meta["geotransform"], labels.shape)
    elif meta.get("crs") or meta.get("geotransform"):
        has, lacks = ("crs", "geotransform") if meta.get("crs") else ("geotransform", "crs")
        warnings.warn(f"{side}: field '{has}' without '{lacks}': the map is not georeferenced (no poses.geojson, "
                      "no --start-lonlat); give both, or neither", stacklevel=2)
    return SemanticMap(labels, meta["meters_per_pixel"], meta["classes"], meta.get("crs"), meta.get("geotransform"))


def _check_scale(side: Path, mpp: float, crs: str, gt, shape: tuple[int, int]) -> None:
    """A sidecar's meters_per_pixel must agree with what its crs and geotransform say (within 2 %):
    a nominal 1 m Web Mercator pixel is 0.9 m on the ground at 25 deg N, which would put the odometry
    10 % out of scale. Non-square or sheared pixels, in the CRS or on the ground, are errors (the
    localizer needs square ones)."""
    try:
        g = ground_pixel_size(crs, gt, shape, side)
    except ImportError:
        return
    if abs(g - mpp) > 0.02 * g:
        raise FormatError(f"{side}: field 'meters_per_pixel' is {mpp:g}, but its crs and geotransform give "
                          f"{g:.4g} m/px on the ground at the map centre; expected them to agree within 2 %")


def _read_yaml_file(p: Path, what: str):
    """``yaml.safe_load`` of a small file; errors name it and what it should be."""
    try:
        return safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise FormatError(f"{p}: not valid YAML ({yaml_problem(e)})") from None
    except UnicodeDecodeError as e:
        raise FormatError(f"{p}: not a UTF-8 text file ({e.reason} at byte {e.start}); expected a YAML {what}") from None


def _check_class_names(where: PathLike, field: str, classes) -> tuple[str, ...]:
    """A map's class names: a non-empty list of distinct non-empty strings, at most 255."""
    if not isinstance(classes, (list, tuple)) or not classes or not all(isinstance(c, str) and c for c in classes):
        raise FormatError(f"{where}: {field} is {classes!r}, expected a non-empty list of class names")
    if len(set(classes)) != len(classes):
        raise FormatError(f"{where}: {field} has duplicate names {list(classes)}")
    if len(classes) > 255:
        raise FormatError(f"{where}: {field} has {len(classes)} names, at most 255 allowed")
    return tuple(classes)


def _read_sidecar(side: Path, require_mpp: bool = True) -> dict:
    meta = _read_yaml_file(side, "map sidecar with meters_per_pixel and classes")
    if not isinstance(meta, dict):
        raise FormatError(f"{side}: expected a mapping with meters_per_pixel and classes")
    allowed = {"meters_per_pixel", "classes", "crs", "geotransform", "source", "attribution"}
    unknown = sorted(set(meta) - allowed, key=str)
    if unknown:
        raise FormatError(f"{side}: unknown field(s) {unknown}; expected fields from {sorted(allowed)}")
    out: dict = {}
    mpp = meta.get("meters_per_pixel")
    if mpp is None and require_mpp:
        raise FormatError(f"{side}: field 'meters_per_pixel' missing, expected a positive number (m/px)")
    if mpp is not None:
        if isinstance(mpp, bool) or not isinstance(mpp, (int, float)) or not mpp > 0 or not math.isfinite(mpp):
            raise FormatError(f"{side}: field 'meters_per_pixel' is {mpp!r}, expected a positive number (m/px)")
        out["meters_per_pixel"] = float(mpp)
    out["classes"] = _check_class_names(side, "field 'classes'", meta.get("classes"))
    if meta.get("crs") is not None:
        out["crs"] = str(meta["crs"])
        try:  # checked now, not when the GeoJSON is written after the localization
            from pyproj import CRS

            CRS.from_user_input(out["crs"])
        except ImportError:  # pyproj comes with the geo extra; without it nothing georeferenced is checked
            warnings.warn(f"{side}: pyproj is not installed (the geo extra: pip install -e '.[geo]'), so its crs "
                          f"{out['crs']!r} is not checked, and meters_per_pixel is taken as given, not checked "
                          "against the geotransform's ground scale", stacklevel=3)
        except Exception as e:
            raise FormatError(f"{side}: field 'crs' is {meta['crs']!r}, expected a CRS pyproj knows (e.g. EPSG:32640): "
                              f"{e}") from None
    gt = meta.get("geotransform")
    if gt is not None:
        if (not isinstance(gt, list) or len(gt) != 6
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in gt)):
            raise FormatError(f"{side}: field 'geotransform' is {gt!r}, expected 6 finite numbers (x0, dx, rx, y0, ry, dy)")
        out["geotransform"] = tuple(float(v) for v in gt)
    return out


def grid_pixel_size(gt, where: PathLike = "<map>") -> float:
    """The pixel size of a geotransform in its own units: the length of a column step (rotated grids
    too); square, unsheared pixels required."""
    col, row = math.hypot(gt[1], gt[4]), math.hypot(gt[2], gt[5])
    if not (col > 0 and row > 0) or abs(col - row) > 1e-3 * max(col, row):
        raise FormatError(f"{where}: pixels of {col:.6g} x {row:.6g} CRS units (geotransform {list(gt)}): expected "
                          "square pixels; resample the image to square pixels first (e.g. gdalwarp -tr)")
    if abs(gt[1] * gt[2] + gt[4] * gt[5]) > 1e-3 * col * row:
        raise FormatError(f"{where}: sheared pixels (geotransform {list(gt)}): expected a north-up or rotated grid; "
                          "warp the image first (e.g. gdalwarp)")
    return (col + row) / 2.0


def ground_pixel_size(crs: Optional[str], gt, shape: tuple[int, int], where: PathLike = "<map>") -> float:
    """Ground metres per pixel of a georeferenced grid, at its centre.

    The geodesic (WGS84) lengths of the centre pixel's column and row steps, their geometric mean:
    nearly the nominal size in UTM; in Web Mercator the nominal size is 10 % too large at 25 deg N,
    and its ground pixels are slightly taller than wide on the ellipsoid (0.5 % there), which a single
    metres-per-pixel value splits evenly. The localizer needs square pixels seen from above: non-square
    or sheared ones in the CRS (a rotation is fine) are errors, and so are pixels not square on the
    ground within 1 % (a geographic CRS's equal degree steps are cos(lat) : 1 there, and a non-conformal
    projection's can be too); a grid mirrored on the ground (south-up: image right east, image down
    north) is an error too, since no yaw of a camera looking down matches a mirror image.
    """
    try:
        from pyproj import CRS, Transformer
    except ImportError:  # pragma: no cover - pyproj comes with rasterio in the geo extra
        return grid_pixel_size(gt, where)
    c = CRS.from_user_input(crs)
    nominal = None if c.is_geographic else grid_pixel_size(gt, where)  # squareness in the CRS's own units
    h, w = shape
    unit = c.axis_info[0].unit_conversion_factor if c.axis_info else 1.0

    def at(cc: float, rr: float) -> tuple[float, float]:
        return gt[0] + gt[1] * cc + gt[2] * rr, gt[3] + gt[4] * cc + gt[5] * rr

    try:
        from pyproj import Geod

        to_ll = Transformer.from_crs(c, "EPSG:4326", always_xy=True)
        (lon0, lon1, lon2), (lat0, lat1, lat2) = to_ll.transform(*zip(at(w / 2, h / 2), at(w / 2 + 1, h / 2),
                                                                       at(w / 2, h / 2 + 1)))
        geod = Geod(ellps="WGS84")
        az_col, _, ex = geod.inv(lon0, lat0, lon1, lat1)
        az_row, _, ey = geod.inv(lon0, lat0, lon2, lat2)
        g = math.sqrt(ex * ey)
    except Exception:  # a CRS pyproj cannot invert: the nominal size
        g = float("nan")
    if not (math.isfinite(g) and g > 0):
        if nominal is None:
            raise FormatError(f"{where}: geographic CRS {crs}: its pixels' size on the ground cannot be computed; "
                              "reproject it to a projected CRS (e.g. UTM: gdalwarp -t_srs)")
        return nominal * unit
    turn = (az_row - az_col) % 360.0  # the row step's bearing less the column step's: 90 seen from above
    if abs(turn - 270.0) < 45.0:
        raise FormatError(f"{where}: the geotransform {list(gt)} ({crs}) maps the image mirrored on the ground "
                          f"(image right points to bearing {az_col % 360:.0f} deg, image down to {az_row % 360:.0f} "
                          "deg, as in a south-up grid); expected a map as seen from above: warp it north-up first "
                          "(e.g. gdalwarp in.tif out.tif)")
    if abs(ex - ey) > 0.01 * max(ex, ey) or abs(turn - 90.0) > 1.0:
        # (Web Mercator's ellipsoidal 0.7 % at most passes; a non-conformal projection, e.g. plate carree
        # in metres, does not, any more than degrees do)
        what = (f"pixels of {abs(gt[1]):.3g} x {abs(gt[5]):.3g} degrees" if nominal is None
                else f"pixels of {nominal:.4g} x {nominal:.4g} CRS units")
        hint = "reproject it to a conformal projected CRS"
        if abs(lat0) <= 84.0:
            zone = int((lon0 + 180.0) // 6.0) % 60 + 1
            hint += (f", e.g. gdalwarp -t_srs EPSG:{(32600 if lat0 >= 0 else 32700) + zone} -tr {g:.2g} {g:.2g} "
                     f"in.tif out.tif (UTM zone {zone}{'N' if lat0 >= 0 else 'S'})")
        raise FormatError(f"{where}: {'geographic ' if nominal is None else ''}CRS {crs}: {what} are {ex:.3g} x {ey:.3g} m "
                          f"on the ground at the map centre (steps {turn:.0f} deg apart), not square; expected square "
                          f"pixels: {hint}")
    return g


def _same_crs(a: Optional[str], b: Optional[str]) -> bool:
    """Whether two CRS strings name the same CRS (as strings when pyproj is missing)."""
    if a is None or b is None:
        return a == b
    try:
        from pyproj import CRS

        return CRS.from_user_input(a) == CRS.from_user_input(b)
    except ImportError:  # pragma: no cover - pyproj comes with rasterio in the geo extra
        return str(a) == str(b)


def _read_geotiff_map(p: Path, side: Path) -> SemanticMap:
    try:
        import rasterio
    except ImportError:  # pragma: no cover - optional dependency
        raise FormatError(f"{p}: reading GeoTIFF maps needs rasterio (pip install 'swapf[geo]')") from None
    try:
        with rasterio.open(p) as ds:
            if ds.count != 1:
                raise FormatError(f"{p}: map GeoTIFF has {ds.count} bands, expected 1 band of class ids")
            if ds.dtypes[0] != "uint8":
                raise FormatError(f"{p}: map GeoTIFF has dtype {ds.dtypes[0]}, expected uint8 class ids")
            check_image_pixels(p, ds.width, ds.height, "map GeoTIFF")
            labels = ds.read(1)
            t = ds.transform
            gt = (t.c, t.a, t.b, t.f, t.d, t.e)
            crs = ds.crs.to_string() if ds.crs else None
            tags = ds.tags()
    except rasterio.errors.RasterioError as e:
        raise FormatError(f"{p}: cannot read the map GeoTIFF ({e})") from None
    if not all(math.isfinite(v) for v in gt):
        raise FormatError(f"{p}: the GeoTIFF's transform {list(gt)} is not finite; expected a valid georeference")
    meta = _read_sidecar(side, require_mpp=False) if side.is_file() else {}
    for key, mine in (("crs", crs), ("geotransform", gt)):  # the GeoTIFF's own georeference is the one used
        theirs = meta.get(key)
        if theirs is None:
            continue
        same = (np.allclose(theirs, mine, rtol=1e-9, atol=1e-9) if key == "geotransform" else _same_crs(theirs, mine))
        if not same:
            raise FormatError(f"{side}: field {key!r} is {theirs if key == 'crs' else list(theirs)}, but {p.name} says "
                              f"{mine if key == 'crs' else list(mine)}; expected the same (or leave it out of the sidecar)")
    classes = meta.get("classes")
    if classes is None:
        if "classes" not in tags:
            raise FormatError(f"{p}: no class names: expected a sidecar {side.name} or a 'classes' tag")
        classes = _check_class_names(p, "its 'classes' tag", [s.strip() for s in tags["classes"].split(",")])
    mpp = meta.get("meters_per_pixel")
    if mpp is None and crs is None and tuple(gt) == (0.0, 1.0, 0.0, 0.0, 0.0, 1.0):
        # no georeference at all (rasterio's identity transform): the scale is unknown, as for a PNG
        raise FormatError(f"{p}: a TIFF without a CRS or geotransform, and {side.name} gives no meters_per_pixel; "
                          "expected meters_per_pixel in the sidecar (or a georeferenced GeoTIFF)")
    if mpp is None:
        # without a CRS the geotransform's units are taken as metres: its pixel size (a rotated grid's too)
        mpp = ground_pixel_size(crs, gt, labels.shape, p) if crs is not None else grid_pixel_size(gt, p)
    elif crs is not None:
        _check_scale(side, mpp, crs, gt, labels.shape)
    bad = (labels >= len(classes)) & (labels != IGNORE)
    if bad.any():
        raise FormatError(f"{p}: map holds class ids beyond the {len(classes)} classes")
    return SemanticMap(labels, float(mpp), tuple(classes), crs, gt)


MAP_SUFFIXES = (".png", ".tif", ".tiff")


def check_map_out(path: PathLike, flag: str = "--out") -> None:
    """Fail before any long work when ``path`` cannot take a map and its sidecar."""
    p = Path(path)
    if p.suffix.lower() not in MAP_SUFFIXES:
        raise FormatError(f"{p}: {flag} must end in .png (+ sidecar .yaml) or .tif (GeoTIFF), "
                          f"got {p.suffix or 'no suffix'!r}")
    for q in (p, sidecar_path(p)):
        if q.is_dir():
            raise FormatError(f"{q}: is a folder, expected a file path for the map "
                              f"(and its sidecar {sidecar_path(p).name})")
    check_writable(p.parent, f"{flag}'s folder")


def write_map(path: PathLike, smap: SemanticMap, extra: Optional[dict] = None) -> None:
    """Write ``NAME.png`` and its sidecar ``NAME.yaml`` (or a GeoTIFF when the suffix is .tif)."""
    p = Path(path)
    if smap.labels.dtype != np.uint8 or smap.labels.ndim != 2:
        raise ValueError("map labels must be (H, W) uint8")
    check_map_out(p, "map path")
    meta: dict = {"meters_per_pixel": float(smap.meters_per_pixel), "classes": list(smap.classes)}
    if smap.crs is not None:
        meta["crs"] = smap.crs
    if smap.geotransform is not None:
        meta["geotransform"] = [float(v) for v in smap.geotransform]
    if extra:
        meta.update(extra)
    side = sidecar_path(p)
    side_text = yaml.safe_dump(meta, sort_keys=False)
    if p.suffix.lower() in (".tif", ".tiff"):
        # the old sidecar out just before the new GeoTIFF goes in, the new one back last: never a new GeoTIFF
        # read with an old sidecar; a failed write (a full disk) keeps the old pair
        _write_geotiff_map(p, smap, before_replace=lambda: side.unlink(missing_ok=True))
        atomic_write_text(side, side_text)
        return
    files = {f: (None if text is None else text.encode("utf-8")) for f, text in _world_files(p, smap).items()}
    files = {p: encode_png(smap.labels), **files, side: side_text.encode("utf-8")}
    _replace_together(files, side)


def _replace_together(files: dict[Path, Optional[bytes]], last: Path) -> None:
    """Write several files (None: remove it) as one change, as far as a file system allows: every new file is
    written in full beside its target first, so a failure (a full disk) leaves the old ones as they were; then
    ``last`` is removed, the others renamed into place and ``last`` renamed last. A stop between the renames
    leaves the files without ``last`` (for a map, a clear 'missing sidecar' error), never a mix of two versions
    read as one."""
    staged: dict[Path, Optional[str]] = {}
    try:
        for f, data in files.items():
            if data is None:
                staged[f] = None
                continue
            staged[f] = _stage_file(f, lambda fh, data=data: fh.write(data))
        last.unlink(missing_ok=True)
        for f, tmp in sorted(staged.items(), key=lambda kv: kv[0] == last):
            if tmp is None:
                f.unlink(missing_ok=True)
            else:
                os.replace(tmp, f)
    finally:
        for tmp in staged.values():
            if tmp is not None and os.path.exists(tmp):
                os.unlink(tmp)


def _world_files(p: Path, smap: SemanticMap) -> dict[Path, Optional[str]]:
    """The GIS side files of a PNG map and their text (None: remove a stale one): ``NAME.pgw`` (the ESRI
    world file: pixel size, rotation and the centre of the top-left pixel) and, with pyproj,
    ``NAME.png.aux.xml`` (GDAL's side file: the crs as WKT), so GIS tools (QGIS, GDAL) place a georeferenced
    map as swapf does; the sidecar stays what swapf reads. A map that is not georeferenced removes stale
    ones (they would place it where an earlier map was)."""
    pgw, aux = p.with_suffix(".pgw"), p.with_name(p.name + ".aux.xml")
    if smap.geotransform is None:
        return {pgw: None, aux: None}
    c, a, b, f, d, e = (float(v) for v in smap.geotransform)
    world = "".join(f"{v!r}\n" for v in (a, d, b, e, c + 0.5 * (a + b), f + 0.5 * (d + e)))
    wkt = None
    if smap.crs is not None:
        try:
            import pyproj
        except ImportError:  # the geo extra is not installed: the world file alone (no crs for GIS tools)
            pyproj = None
        if pyproj is not None:
            try:
                wkt = pyproj.CRS.from_user_input(smap.crs).to_wkt(pyproj.enums.WktVersion.WKT1_GDAL)
            except pyproj.exceptions.CRSError as e:
                raise FormatError(f"{p}: crs {smap.crs!r} is not a CRS pyproj knows ({e}); expected e.g. EPSG:32640")
    if not wkt:
        return {pgw: world, aux: None}
    from xml.sax.saxutils import escape

    return {pgw: world, aux: f"<PAMDataset>\n  <SRS>{escape(wkt)}</SRS>\n</PAMDataset>\n"}


def _write_geotiff_map(p: Path, smap: SemanticMap, before_replace=None) -> None:
    import rasterio
    from rasterio.transform import Affine

    gt = smap.geotransform or (0.0, smap.meters_per_pixel, 0.0, 0.0, 0.0, -smap.meters_per_pixel)
    transform = Affine(gt[1], gt[2], gt[0], gt[4], gt[5], gt[3])
    p.parent.mkdir(parents=True, exist_ok=True)  # as for a PNG map
    # a fresh temp name (mkstemp, O_EXCL): a fixed one could be a planted symlink, and GDAL would write
    # through it over another file
    fd, name = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        with rasterio.open(
            tmp, "w", driver="GTiff", height=smap.labels.shape[0], width=smap.labels.shape[1], count=1,
            dtype="uint8", crs=smap.crs, transform=transform, nodata=IGNORE, compress="deflate",
        ) as ds:
            ds.write(smap.labels, 1)
            ds.update_tags(classes=",".join(smap.classes))
            # for GIS viewers: the classes' colours (the previews' palette) and what the band holds
            from localize.taxonomy import palette

            pal = palette(smap.classes)
            ds.write_colormap(1, {i: (*map(int, pal[i]), 255) for i in range(256)})
            ds.set_band_description(1, "class id: " + ", ".join(f"{i} {c}" for i, c in enumerate(smap.classes))
                                    + f", {IGNORE} unknown")
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a map is for other tools and users too
        if before_replace is not None:
            before_replace()
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)  # a failed write leaves nothing behind


# --------------------------------------------------------------------------- label frames
_FRAME_RE = re.compile(r"^(\d{6,})\.png$")


def frame_name(index: int) -> str:
    return f"{index:06d}.png"


def list_label_frames(folder: PathLike) -> dict[int, Path]:
    """Frame index -> path for every ``NNNNNN.png`` in ``folder`` (other files are ignored)."""
    d = Path(folder)
    if not d.is_dir():
        raise FormatError(f"{d}: label folder " + ("is a file, expected a folder of NNNNNN.png label frames"
                                                    if d.exists() else "not found"))
    out = {}
    for p in d.iterdir():
        m = _FRAME_RE.match(p.name)
        if m:
            i = int(m.group(1))
            if i in out:  # 000001.png and 0000001.png: which one counts would follow the listing order
                a, b = sorted((out[i].name, p.name))
                raise FormatError(f"{d}: {a} and {b} are both frame {i}; expected one file per frame")
            out[i] = p
    if not out:
        # name what is there: frames written as 000000.PNG or frame_0.png by another tool are not taken
        # silently for other files, and the user sees why none was found
        others = sorted(p.name for p in d.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff"))
        lossy = any(Path(n).suffix.lower() in (".jpg", ".jpeg") for n in others)
        seen = (f"; it holds {len(others)} other image file(s), e.g. {', '.join(others[:3])}: label frames are named "
                "NNNNNN.png (six or more digits, the frame index; lower-case .png), single-channel class ids saved "
                "losslessly" + (" (a JPEG's compression changes class ids: write the labels again as PNG, do not "
                                "rename a JPEG)" if lossy else "")) if others else ""
        raise FormatError(f"{d}: no label frames (expected files named 000000.png, 000001.png, ...){seen}")
    return dict(sorted(out.items()))


def read_label_frame(path: PathLike, n_classes: int) -> np.ndarray:
    """Read one UAV label frame (single-channel uint8 UAV class ids, 255 = unknown)."""
    return read_label_png(path, n_classes, what="label frame")


def write_label_frame(folder: PathLike, index: int, labels: np.ndarray) -> Path:
    p = Path(folder) / frame_name(index)
    if labels.dtype != np.uint8 or labels.ndim != 2:
        raise ValueError("label frames must be (H, W) uint8")
    write_png(p, labels)
    return p


# --------------------------------------------------------------------------- camera
@dataclass(frozen=True)
class Camera:
    """Nadir pinhole camera of the label frames: image size in pixels and horizontal FOV."""

    width: int
    height: int
    hfov_deg: float

    def __post_init__(self) -> None:
        """Checked when built in Python too (camera.yaml's reader says which file). A field of view in
        radians passes this check; :func:`narrow_fov_warning` flags it."""
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"Camera.{k}: got {v!r}, expected a positive whole number of pixels")
            object.__setattr__(self, k, int(v))  # a numpy integer as a plain int (camera.yaml, JSON)
        if isinstance(self.hfov_deg, bool) or not (isinstance(self.hfov_deg, numbers.Real) and 0 < self.hfov_deg < 180):
            raise ValueError(f"Camera.hfov_deg: got {self.hfov_deg!r}, expected degrees in (0, 180)")
        object.__setattr__(self, "hfov_deg", float(self.hfov_deg))

    def meters_per_pixel(self, alt: np.ndarray | float) -> np.ndarray | float:
        """Ground sampling distance s = 2 alt tan(hfov/2) / W (m/px) at altitude ``alt`` (m)."""
        return 2.0 * np.asarray(alt) * math.tan(math.radians(self.hfov_deg) / 2.0) / self.width


#: a horizontal field of view under this many degrees is more likely radians than degrees (pi = 3.14)
NARROW_FOV_DEG = 3.2


def narrow_fov_warning(hfov_deg: float, where: str) -> Optional[str]:
    """A warning when ``hfov_deg`` looks like radians (a field of view under 3.2 deg), else None: the
    localizer would then scale every frame's footprint ~57x too small and may still claim convergence."""
    if hfov_deg >= NARROW_FOV_DEG:
        return None
    return (f"{where}: hfov_deg {hfov_deg:g} is a very narrow field of view; if it is in radians, write "
            f"{math.degrees(hfov_deg):.4g} (degrees)")


def read_camera(path: PathLike) -> Camera:
    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, "camera file")
    meta = _read_yaml_file(p, "camera file with width, height, hfov_deg")
    if not isinstance(meta, dict):
        raise FormatError(f"{p}: expected a mapping with width, height, hfov_deg")
    unknown = sorted(set(meta) - {"width", "height", "hfov_deg"}, key=str)
    if unknown:
        raise FormatError(f"{p}: unknown field(s) {unknown}; expected width, height, hfov_deg")
    missing = [k for k in ("width", "height", "hfov_deg") if k not in meta]
    if missing:
        raise FormatError(f"{p}: missing field(s) {missing}; expected width, height (pixels) and hfov_deg (degrees)")
    for k in ("width", "height"):
        v = meta.get(k)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise FormatError(f"{p}: field {k!r} is {v!r}, expected a positive integer (pixels)")
    h = meta.get("hfov_deg")
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not 0 < h < 180:
        raise FormatError(f"{p}: field 'hfov_deg' is {h!r}, expected degrees in (0, 180)")
    return Camera(int(meta["width"]), int(meta["height"]), float(h))


def write_camera(path: PathLike, cam: Camera) -> None:
    atomic_write_text(path, yaml.safe_dump({"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg}, sort_keys=False))


# --------------------------------------------------------------------------- CSV tables
def csv_rows(path: PathLike, required: Sequence[str], optional: Sequence[str] = (), what: str = "table") -> Iterator[tuple[int, dict[str, str]]]:
    """Check a CSV file's header, then yield (line number, {column: cell}) for each non-empty row.

    Errors name the file, the row and what was expected: a missing file, an empty file, missing,
    unknown or duplicate columns, a row with the wrong number of fields.
    """
    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, f"{what} file")
    try:
        # utf-8-sig: a byte-order mark (as spreadsheet programs write) is not part of the first column's name
        with open(p, newline="", encoding="utf-8-sig") as fh:
            yield from _csv_rows(p, fh, required, optional)
    except csv.Error as e:  # e.g. an unbalanced quote that swallows the rest of the file into one field
        raise FormatError(f"{p}: not a readable CSV {what} ({e}); an unbalanced double quote?") from None
    except UnicodeDecodeError as e:
        raise FormatError(f"{p}: not a UTF-8 text file ({e.reason} at byte {e.start}); expected a CSV {what} "
                          f"with a header {','.join(required)}") from None


def _csv_rows(p: Path, fh, required: Sequence[str], optional: Sequence[str]) -> Iterator[tuple[int, dict[str, str]]]:
    reader = csv.reader(fh)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise FormatError(f"{p}: empty file, expected a header {','.join(required)}") from None
    extra = f" (+ optional {list(optional)})" if optional else ""
    missing = [c for c in required if c not in header]
    if missing:
        raise FormatError(f"{p}: missing column(s) {missing}; header is {header}, expected {list(required)}{extra}")
    unknown = [c for c in header if c not in required and c not in optional]
    if unknown:
        empty = " (an empty column name: a comma at the end of the header?)" if "" in unknown else ""
        raise FormatError(f"{p}: unknown column(s) {unknown}{empty}; expected {list(required)}{extra}")
    if len(set(header)) != len(header):
        raise FormatError(f"{p}: duplicate column names in header {header}")
    for row in reader:
        lineno = reader.line_num  # the file's line (1 = header), blank lines counted
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise FormatError(f"{p}: line {lineno} has {len(row)} fields, expected {len(header)} ({','.join(header)})")
        yield lineno, dict(zip(header, row))


_NUMBER_RE = re.compile(r"\s*[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?\s*|\s*[-+]?(?:nan|inf|infinity)\s*",
                        re.IGNORECASE | re.ASCII)


def csv_number(path: PathLike, lineno: int, column: str, cell: str) -> float:
    """One finite number from a CSV cell, or an error naming the file, line (of the file, header = 1) and column.
    Plain decimal notation only (Python's float() also takes '1_5' and non-ASCII digits)."""
    try:
        if not _NUMBER_RE.fullmatch(cell):
            raise ValueError(cell)
        v = float(cell)
    except ValueError:
        raise FormatError(f"{path}: line {lineno}, column {column!r}: {cell!r} is not a number") from None
    if not math.isfinite(v):
        raise FormatError(f"{path}: line {lineno}, column {column!r}: {cell!r}, expected a finite number")
    return v


def _read_csv(path: PathLike, required: Sequence[str], optional: Sequence[str], what: str,
              lines: Optional[list] = None, may_be_nan: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """The numeric columns of a CSV; ``lines`` (if given) receives each data row's line in the file;
    the columns in ``may_be_nan`` may hold 'nan' (a value the writer did not have)."""
    p = Path(path)
    header: list[str] = []
    rows = []
    line_of = [] if lines is None else lines
    for lineno, row in csv_rows(p, required, optional, what):
        header = list(row)
        rows.append([math.nan if name in may_be_nan and cell.strip().lower() == "nan" else
                     csv_number(p, lineno, name, cell) for name, cell in row.items()])
        line_of.append(lineno)
    if not rows:
        raise FormatError(f"{p}: no data rows")
    arr = np.asarray(rows, dtype=np.float64)
    cols = {name: arr[:, i] for i, name in enumerate(header)}
    frames = cols["frame"]
    wrong = (frames != np.round(frames)) | (frames < 0) | (frames > 2**53)  # 2**53: exact in float64 and int64
    if np.any(wrong):
        bad = int(np.argmax(wrong))
        raise FormatError(f"{p}: line {line_of[bad]}, column 'frame': {frames[bad]:.17g}, expected a non-negative "
                          "integer (at most 2**53)")
    cols["frame"] = frames.astype(np.int64)
    d = np.diff(cols["frame"])
    if np.any(d <= 0):
        bad = int(np.argmax(d <= 0)) + 1
        raise FormatError(f"{p}: line {line_of[bad]}, column 'frame': {cols['frame'][bad]} after {cols['frame'][bad - 1]}, expected strictly increasing frame indices")
    return cols


def _write_csv(path: PathLike, columns: dict[str, np.ndarray], int_cols: Sequence[str] = ("frame",)) -> None:
    names = list(columns)
    n = len(next(iter(columns.values())))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for i in range(n):
        row = []
        for name in names:
            v = columns[name][i]
            row.append(str(int(v)) if name in int_cols else repr(float(v)))
        w.writerow(row)
    atomic_write_text(path, buf.getvalue())


@dataclass
class Telemetry:
    """Per-frame odometry. vx forward, vy right (m/s, body frame), yaw_rate rad/s (clockwise +).

    ``alt`` (m above ground) and ``yaw`` (compass heading, rad) are optional columns.
    """

    frame: np.ndarray
    t: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    yaw_rate: np.ndarray
    alt: Optional[np.ndarray] = None
    yaw: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return len(self.frame)

    def rows(self, keep: np.ndarray) -> "Telemetry":
        """The rows ``keep`` (a boolean mask or indices) selects, every column alike."""
        pick = (lambda a: None if a is None else np.asarray(a)[keep])
        return Telemetry(pick(self.frame), pick(self.t), pick(self.vx), pick(self.vy), pick(self.yaw_rate),
                         pick(self.alt), pick(self.yaw))

    def check(self, where: str = "telemetry") -> None:
        """What read_telemetry guarantees, for a Telemetry built in code: one row per frame in every column,
        whole frame numbers each once in increasing order, positive altitudes; ValueError naming the field."""
        n = len(np.asarray(self.frame))
        for name in ("frame", "t", "vx", "vy", "yaw_rate", "alt", "yaw"):
            col = getattr(self, name)
            if col is not None and (np.ndim(col) != 1 or len(col) != n):
                raise ValueError(f"{where}: {name} has shape {np.shape(col)}, expected ({n},): one value per row "
                                 f"(frame has {n})")
        f = np.asarray(self.frame)
        if f.dtype.kind == "u":  # np.diff of unsigned numbers wraps: decreasing frames would pass as increasing
            f = f.astype(np.int64)
        if n and not (np.all(np.isfinite(f.astype(float))) and np.all(f == np.round(f))):
            i = int(np.argmax(~np.isfinite(f.astype(float)) | (f != np.round(f))))
            raise ValueError(f"{where}: row {i}, frame {f[i]}: expected whole frame numbers")
        if n > 1 and np.any(np.diff(f) <= 0):
            i = int(np.argmax(np.diff(f) <= 0)) + 1
            raise ValueError(f"{where}: row {i}, frame {f[i]} after frame {f[i - 1]}: expected each frame once, in "
                             "increasing order")
        if self.alt is not None and not np.all(np.asarray(self.alt) > 0):
            i = int(np.argmax(~(np.asarray(self.alt) > 0)))
            raise ValueError(f"{where}: row {i}, alt {self.alt[i]}: expected a positive altitude above ground (m)")


TELEMETRY_COLUMNS = ("frame", "t", "vx", "vy", "yaw_rate")


def read_telemetry(path: PathLike) -> Telemetry:
    lines: list[int] = []
    cols = _read_csv(path, TELEMETRY_COLUMNS, ("alt", "yaw"), "telemetry", lines)
    t = cols["t"]
    d = np.diff(t)
    if np.any(d <= 0):
        bad = int(np.argmax(d <= 0)) + 1
        raise FormatError(f"{path}: line {lines[bad]}, column 't': {t[bad]} after {t[bad - 1]}, expected strictly increasing time (s)")
    if "alt" in cols and np.any(cols["alt"] <= 0):
        bad = int(np.argmax(cols["alt"] <= 0))
        raise FormatError(f"{path}: line {lines[bad]}, column 'alt': {cols['alt'][bad]}, expected a positive altitude (m above ground)")
    return Telemetry(cols["frame"], t, cols["vx"], cols["vy"], cols["yaw_rate"], cols.get("alt"), cols.get("yaw"))


def write_telemetry(path: PathLike, tel: Telemetry) -> None:
    cols = {"frame": tel.frame, "t": tel.t, "vx": tel.vx, "vy": tel.vy, "yaw_rate": tel.yaw_rate}
    if tel.alt is not None:
        cols["alt"] = tel.alt
    if tel.yaw is not None:
        cols["yaw"] = tel.yaw
    _write_csv(path, cols)


@dataclass
class Trajectory:
    """Poses per frame: x, y (m, map frame), alt (m), yaw (rad). Optional t, std_xy, converged."""

    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    alt: np.ndarray
    yaw: np.ndarray
    t: Optional[np.ndarray] = None
    std_xy: Optional[np.ndarray] = None
    converged: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        # a mask, whatever it came as (0/1 from a CSV read by another tool): integer arrays would index
        # frames and invert bitwise in the metrics and plots
        if self.converged is not None:
            self.converged = np.asarray(self.converged).astype(bool)

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def poses(self) -> np.ndarray:
        """(T, 4) float64: x, y, alt, yaw."""
        return np.stack([self.x, self.y, self.alt, self.yaw], axis=1)


def read_gt(path: PathLike) -> Trajectory:
    lines: list[int] = []
    c = _read_csv(path, ("frame", "x", "y", "alt", "yaw"), (), "ground truth", lines)
    if np.any(c["alt"] <= 0):  # as in the telemetry: the altitude error is reported relative to it
        bad = int(np.argmax(c["alt"] <= 0))
        raise FormatError(f"{path}: line {lines[bad]}, column 'alt': {c['alt'][bad]}, expected a positive altitude (m above ground)")
    return Trajectory(c["frame"], c["x"], c["y"], c["alt"], c["yaw"])


def write_gt(path: PathLike, traj: Trajectory) -> None:
    _write_csv(path, {"frame": traj.frame, "x": traj.x, "y": traj.y, "alt": traj.alt, "yaw": traj.yaw})


POSES_COLUMNS = ("frame", "t", "x", "y", "alt", "yaw", "std_xy", "converged")


def read_poses(path: PathLike) -> Trajectory:
    # write_poses: nan when unknown (std_xy), and the whole pose on a frame without an estimate
    lines: list[int] = []
    c = _read_csv(path, POSES_COLUMNS, (), "poses", lines, may_be_nan=("t", "x", "y", "alt", "yaw", "std_xy"))
    t_nan = np.isnan(c["t"])
    pose = np.column_stack([c["x"], c["y"], c["alt"], c["yaw"]])
    some = np.isnan(pose).any(1) & ~np.isnan(pose).all(1)
    t_back = np.zeros(len(c["t"]), bool)
    if not t_nan.any() and len(c["t"]) > 1:
        t_back[1:] = np.diff(c["t"]) <= 0
    for name, bad, expected in (("converged", ~np.isin(c["converged"], (0, 1)), "0 or 1"),
                                ("std_xy", c["std_xy"] < 0, "a standard deviation >= 0 (or nan: unknown)"),
                                ("t", t_nan & ~t_nan.all(), "seconds on every row (or nan on all: no timestamps)"),
                                ("t", t_back, "times increasing from row to row"),
                                ("alt", c["alt"] <= 0, "an altitude above ground > 0 (or nan: no estimate)"),
                                ("x", some, "a whole pose (x, y, alt and yaw), or nan in all four (no estimate)"),
                                ("converged", (c["converged"] == 1) & np.isnan(pose).all(1),
                                 "0 on a frame without an estimate (nan pose)")):
        if np.any(bad):
            i = int(np.argmax(bad))
            raise FormatError(f"{path}: line {lines[i]}, column {name!r}: {c[name][i]:g}, expected {expected}")
    t = None if t_nan.all() else c["t"]  # written without timestamps: none, not frame numbers read as seconds
    return Trajectory(c["frame"], c["x"], c["y"], c["alt"], c["yaw"], t, c["std_xy"], c["converged"].astype(bool))


def write_poses(path: PathLike, traj: Trajectory) -> None:
    """poses.csv (:data:`POSES_COLUMNS`); unknown values as nan: ``t`` of a trajectory without timestamps
    (not its frame numbers, which would read back as seconds), ``std_xy``, a frame's pose without an
    estimate."""
    n = len(traj)
    t = traj.t if traj.t is not None else np.full(n, np.nan)
    std = traj.std_xy if traj.std_xy is not None else np.full(n, np.nan)
    conv = traj.converged if traj.converged is not None else np.zeros(n, bool)
    conv = conv & ~np.isnan(np.column_stack([traj.x, traj.y, traj.alt, traj.yaw])).all(1)  # no pose: claims nothing
    _write_csv(
        path,
        {"frame": traj.frame, "t": t, "x": traj.x, "y": traj.y, "alt": traj.alt, "yaw": traj.yaw, "std_xy": std, "converged": conv.astype(int)},
        int_cols=("frame", "converged"),
    )


def write_tum(path: PathLike, traj: Trajectory) -> None:
    """TUM trajectory ``t tx ty tz qx qy qz qw`` in a right-handed z-up world frame (east-north-up on a
    north-up map), for tools such as evo.

    tx = x, ty = -y (map up = +ty), tz = alt. The orientation is the vehicle's body frame as in ROS
    REP 103 (x forward, y left, z up): the rotation about z by pi/2 - yaw, the heading counted
    counter-clockwise from +tx, since yaw counts clockwise from map up. So the body x axis points
    along the direction of travel (yaw 0, heading map up: +ty). A frame without an estimate (NaN pose)
    is left out: TUM has no empty pose, and evo would score a NaN line as NaN. Needs the trajectory's
    timestamps (``t``, seconds): frame numbers in their place would pass for seconds.
    """
    if traj.t is None:
        raise ValueError(f"{path}: the trajectory has no timestamps (t); a TUM line needs one in seconds")
    t = traj.t
    half = (np.pi / 2 - np.asarray(traj.yaw)) / 2.0
    lines = [
        f"{ti:.6f} {x:.4f} {-y:.4f} {a:.4f} 0 0 {math.sin(h):.9f} {math.cos(h):.9f}"
        for ti, x, y, a, h in zip(t, traj.x, traj.y, traj.alt, half)
        if math.isfinite(ti) and math.isfinite(x) and math.isfinite(y) and math.isfinite(a) and math.isfinite(h)
    ]
    atomic_write_text(path, "# swapf trajectory: timestamp tx ty tz qx qy qz qw (tx=x, ty=-y, tz=alt, m)\n" + "\n".join(lines) + "\n")


def read_tum(path: PathLike) -> Trajectory:
    """A trajectory written by :func:`write_tum`. TUM has no frame column: the poses are numbered 0, 1, ...
    by line, and write_tum leaves out frames without an estimate, so match them to other data by their
    timestamps ``t``, not by these numbers."""
    rows = []
    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, "TUM trajectory file")
    names = ("t", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (Windows editors) as the CSV readers allow
    except UnicodeDecodeError as e:
        raise FormatError(f"{p}: not a UTF-8 text file ({e.reason} at byte {e.start}); expected a TUM trajectory "
                          "(lines of 't tx ty tz qx qy qz qw')") from None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 8:
            raise FormatError(f"{p}: line {lineno} has {len(parts)} fields, expected 8 (t tx ty tz qx qy qz qw)")
        rows.append([csv_number(p, lineno, name, v) for name, v in zip(names, parts)])
    if not rows:
        raise FormatError(f"{p}: no poses (expected lines of 't tx ty tz qx qy qz qw')")
    a = np.asarray(rows)
    yaw = np.pi / 2 - 2.0 * np.arctan2(a[:, 6], a[:, 7])  # inverse of write_tum's heading
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    return Trajectory(np.arange(len(a)), a[:, 1], -a[:, 2], a[:, 3], yaw, t=a[:, 0])


def check_frames_match(tel: Telemetry, frames: Sequence[int], tel_path: PathLike, labels_path: PathLike) -> None:
    """Telemetry rows and label frames must name the same frame indices."""
    a, b = set(tel.frame.tolist()), set(int(f) for f in frames)
    only_tel = sorted(a - b)
    only_lab = sorted(b - a)
    if only_tel:
        raise FormatError(f"{labels_path}: label frame(s) missing for telemetry frame(s) {only_tel[:10]}{' ...' if len(only_tel) > 10 else ''} listed in {tel_path}")
    if only_lab:
        raise FormatError(f"{tel_path}: no telemetry row for label frame(s) {only_lab[:10]}{' ...' if len(only_lab) > 10 else ''} found in {labels_path}")


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
