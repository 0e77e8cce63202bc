"""Turn a large satellite image into a semantic map by sliding-window inference.

Windows of ``crop`` x ``crop`` pixels at a step of ``stride`` (the last row and column of windows
end on the image edge) are run in batches; their logits are summed and divided by the number of
windows covering each pixel (logits averaged in the overlaps, as mmsegmentation's ``slide`` mode),
then the argmax is the class. The logits are kept only for the band of rows the current row of
windows covers (``(C + 1) x crop x W`` floats with the counts, allocated once), never for the whole image;
the image (3 bytes a pixel, as
uint8 RGB) and its labels (1 byte) are held whole, so memory grows with the image by 4 bytes a pixel
(a 16-bit GeoTIFF's bands, 6 more, while they are stretched to 8 bits).

A GeoTIFF in (rasterio) gives a georeferenced map out (``crs`` and ``geotransform`` in the sidecar,
with a world file ``MAP.pgw`` and ``MAP.png.aux.xml`` for GIS tools, or in the GeoTIFF when ``--out``
ends in .tif). The sidecar ``MAP.yaml`` holds ``meters_per_pixel``
(``--mpp``, or the GeoTIFF's ground pixel size: in a projected CRS, its grid pixel size corrected by the
projection's scale at the image centre) and the checkpoint's class names.

Example::

    swapf segment-map --checkpoint checkpoints/unet_vgg16_dubai-sat4 --image data/dubai/tile8_part3.jpg \\
        --out runs/tile8_map/map.png --mpp 1.0 --backend onnx
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from localize.argtypes import int_at_least, out_path, positive_float, positive_int
from localize.formats import (FormatError, SemanticMap, check_map_out, grid_pixel_size, ground_pixel_size,
                              check_image_pixels, not_a_file, stretch_to_uint8, write_map)
from localize.taxonomy import IGNORE


@dataclass
class GeoImage:
    """An RGB image and its georeference (None for a plain PNG/JPG)."""

    rgb: np.ndarray
    crs: Optional[str] = None
    geotransform: Optional[tuple[float, ...]] = None
    #: (H, W) bool, False where the GeoTIFF has no data (its nodata value, internal mask or alpha); None: all valid
    valid: Optional[np.ndarray] = None


def rgb_bands(colorinterp) -> list[int]:
    """The GeoTIFF's (1-based) red, green and blue band numbers from its colour interpretation, so a
    BGR-ordered or a B, G, R, NIR file is read as RGB; bands 1, 2, 3 when it does not name all three."""
    from rasterio.enums import ColorInterp

    ci = list(colorinterp)
    want = (ColorInterp.red, ColorInterp.green, ColorInterp.blue)
    if all(c in ci for c in want):
        return [ci.index(c) + 1 for c in want]
    return [1, 2, 3]


def read_geo_image(path: str | Path) -> GeoImage:
    """Read PNG/JPG (OpenCV) or GeoTIFF (rasterio, georeference kept; its red, green and blue bands by
    their colour interpretation, else the first three). NaN or infinite pixels of a float GeoTIFF are
    nodata, as its declared nodata value, mask or alpha band are.

    Images deeper than 8 bits (16-bit PNG/TIFF, uint16 or float GeoTIFF bands) are stretched to uint8
    by :func:`stretch_to_uint8`.
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise not_a_file(p, "image file")
    if p.suffix.lower() not in (".tif", ".tiff"):
        from localize.formats import decode_image_file

        # EXIF not applied; 16 bits kept (stretched below, as training reads them); a PNG's alpha kept
        img = decode_image_file(p, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_IGNORE_ORIENTATION)
        valid = None
        if img.ndim == 2 or img.shape[2] == 1:
            print(f"note: {p}: a single-band (grayscale) image; the segmenter was trained on colour", file=sys.stderr)
            img = cv2.cvtColor(img.reshape(img.shape[:2]), cv2.COLOR_GRAY2BGR)
        elif img.shape[2] == 4:  # transparent pixels are no data, as a GeoTIFF's alpha band is
            valid = img[..., 3] > 0
            img = np.ascontiguousarray(img[..., :3])
            if valid.all():
                valid = None
            elif not valid.any():
                raise FormatError(f"{p}: every pixel is transparent (alpha 0): no image data to segment")
        # to RGB in place: a second full copy of a large image doubled its footprint while it was read
        return GeoImage(stretch_to_uint8(cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=img), p, valid=valid), valid=valid)
    import rasterio

    try:
        with rasterio.open(p) as ds:
            if ds.count < 3:
                raise FormatError(f"{p}: GeoTIFF has {ds.count} band(s), expected at least 3 (RGB)")
            check_image_pixels(p, ds.width, ds.height, "GeoTIFF")
            bands = rgb_bands(ds.colorinterp)
            if ds.count > 3 and bands == [1, 2, 3] and [c.name for c in ds.colorinterp[:3]] != ["red", "green", "blue"]:
                # e.g. B, G, R, NIR without colour interpretation: read in the wrong order, the map is wrong
                print(f"note: {p}: {ds.count} bands, and its colour interpretation does not name red, green and blue: "
                      "bands 1, 2, 3 are read as R, G, B (set the bands' colour interpretation, e.g. gdal_edit.py "
                      "-colorinterp_1 red, if they are in another order)", file=sys.stderr)
            arr = ds.read(bands)
            # GDAL's mask of the dataset: its nodata value, internal mask or alpha band (all valid if none)
            valid = ds.dataset_mask() > 0 if ds.nodata is not None or any(
                f != rasterio.enums.MaskFlags.all_valid for b in bands for f in ds.mask_flag_enums[b - 1]) else None
            t = ds.transform
            gt = (t.c, t.a, t.b, t.f, t.d, t.e)
            crs = ds.crs.to_string() if ds.crs else None
    except rasterio.errors.RasterioIOError as e:
        raise FormatError(f"{p}: cannot read GeoTIFF ({e})") from None
    if np.issubdtype(arr.dtype, np.floating):  # a float band's NaN / inf: no data, whatever the file declares
        finite = np.isfinite(arr).all(axis=0)
        if not finite.all():
            valid = finite if valid is None else valid & finite
    if valid is not None and valid.all():
        valid = None
    if valid is not None and not valid.any():
        raise FormatError(f"{p}: every pixel is nodata (its nodata value, mask or alpha band): nothing to segment")
    rgb = stretch_to_uint8(arr.transpose(1, 2, 0), p, valid=valid)  # a view: no transposed copy of a deep image
    has_geo = crs is not None or gt != (0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    return GeoImage(np.ascontiguousarray(rgb), crs if has_geo else None, gt if has_geo else None, valid)


def _check_windows(crop: int, stride: int) -> None:
    if stride < 1 or crop < 1 or stride > crop:
        raise ValueError(f"crop {crop} and stride {stride}: expected 1 <= stride <= crop (windows must overlap or touch)")


def window_starts(n: int, crop: int, stride: int) -> list[int]:
    """Window starts along an axis of ``n`` pixels: 0, stride, ... with the last ending at ``n``."""
    if n <= crop:
        return [0]
    starts = list(range(0, n - crop, stride))
    starts.append(n - crop)
    return sorted(set(starts))


def sliding_window_labels(image: np.ndarray, logits_fn: Callable[[np.ndarray], np.ndarray], num_classes: int,
                          crop: int = 512, stride: int = 384, batch: int = 2, progress: bool = False,
                          return_logits: bool = False):
    """Labels (H, W) uint8 of ``image`` (H, W, 3) uint8 from windowed logits averaged in overlaps.

    ``logits_fn`` maps (B, h, w, 3) uint8 to (B, C, h, w) float32 logits. With ``return_logits`` the
    averaged (C, H, W) float32 logits are returned too (tests; this holds the whole image's logits).
    """
    from tqdm import tqdm

    _check_windows(crop, stride)
    H, W = image.shape[:2]
    ch, cw = min(crop, H), min(crop, W)
    rows, cols = window_starts(H, ch, stride), window_starts(W, cw, stride)
    labels = np.empty((H, W), np.uint8)
    full = np.zeros((num_classes, H, W), np.float32) if return_logits else None
    band_top = 0  # first row not yet final
    # the band holds rows band_top .. band_top + ch: one window row's logits summed, allocated once (rows
    # moved up in place as they become final; growing it by concatenation held three copies at a time)
    acc = np.zeros((num_classes, ch, W), np.float32)
    cnt = np.zeros((ch, W), np.float32)
    bar = tqdm(total=len(rows) * len(cols), desc="segment-map", unit="window", disable=not progress)
    for i, r0 in enumerate(rows):
        r1 = r0 + ch
        for j in range(0, len(cols), batch):
            cs = cols[j:j + batch]
            tiles = np.stack([image[r0:r1, c0:c0 + cw] for c0 in cs])
            lg = np.asarray(logits_fn(tiles), np.float32)
            if lg.shape != (len(cs), num_classes, ch, cw):
                raise ValueError(f"model returned logits of shape {lg.shape}, expected {(len(cs), num_classes, ch, cw)}")
            for c0, l in zip(cs, lg):
                acc[:, r0 - band_top:r1 - band_top, c0:c0 + cw] += l
                cnt[r0 - band_top:r1 - band_top, c0:c0 + cw] += 1
            bar.update(len(cs))
        # rows above the next window row are final
        final = rows[i + 1] if i + 1 < len(rows) else H
        n = final - band_top
        if n > 0:
            for x0 in range(0, W, _ARGMAX_COLS):  # in column blocks: the mean and argmax temporaries stay small
                x1 = min(W, x0 + _ARGMAX_COLS)
                avg = acc[:, :n, x0:x1] / cnt[None, :n, x0:x1]
                labels[band_top:final, x0:x1] = avg.argmax(0)
                if full is not None:
                    full[:, band_top:final, x0:x1] = avg
            # the band's other rows up by n, in blocks of n rows (a block and its destination never overlap, so
            # no temporary copy), then the freed rows zeroed for the next window row
            for k in range(0, ch - n, n):
                m = min(n, ch - n - k)
                acc[:, k:k + m] = acc[:, k + n:k + n + m]
                cnt[k:k + m] = cnt[k + n:k + n + m]
            acc[:, ch - n:] = 0
            cnt[ch - n:] = 0
            band_top = final
    bar.close()
    return (labels, full) if return_logits else labels


#: columns per block of the band's mean and argmax (bounded temporaries whatever the image's width)
_ARGMAX_COLS = 1024


@dataclass
class SegmentMapResult:
    out: str
    shape: tuple[int, int]
    classes: list[str]
    windows: int
    seconds: float
    georeferenced: bool
    meters_per_pixel: float = 1.0
    mpp_note: str = ""  # how meters_per_pixel was chosen when it was not given


def segment_map(checkpoint, image, out, mpp: Optional[float] = None, crop: int = 512, stride: int = 384,
                batch: int = 2, backend: str = "torch", device: str = "auto", threads: Optional[int] = None,
                expected_classes=None, progress: bool = True, engine=None, mpp_name: str = "--mpp",
                section: Optional[str] = None) -> SegmentMapResult:
    """Segment ``image`` with the checkpoint and write ``out`` (+ its ``.yaml`` sidecar).

    ``mpp``: metres per pixel; default the GeoTIFF's ground pixel size (projected CRS, corrected by the
    projection's scale at the image centre; pixels not square on the ground, e.g. a geographic CRS's
    equal degree steps, and a grid mirrored on the ground are errors), else 1.0 with a note in the
    sidecar's ``source``. ``mpp_name``: what errors call it (``swapf run``: ``inputs.satellite_mpp``);
    ``section``: the config section whose ``checkpoint`` and ``device`` errors name (``swapf run``:
    ``map_segment``), else the options ``--checkpoint`` and ``--device``.
    """
    from pipelines.infer import check_classes, make_backend, setting_names

    from seg.checkpoint import checkpoint_dir

    t0 = time.perf_counter()
    _check_windows(crop, stride)  # before the image is read and the graph exported
    checkpoint = checkpoint_dir(checkpoint, setting_names(section)[0])  # a model.safetensors stands for its folder
    check_map_out(out)
    if Path(out).resolve() == Path(image).resolve() or Path(out).with_suffix(".yaml").resolve() == Path(image).resolve():
        raise FormatError(f"{out}: the map (or its .yaml sidecar) would overwrite the input image {image}; "
                          "expected another output path")
    img = read_geo_image(image)
    eng = engine or make_backend(checkpoint, backend, device, threads, expected_classes, "the configured map classes",
                                 *setting_names(section))
    if engine is not None:
        check_classes(checkpoint, eng.classes, expected_classes, "the configured map classes")
    source = f"swapf segment-map of {Path(image).name} with {Path(checkpoint).name}"
    if mpp is None:
        if img.geotransform is not None and img.crs:
            mpp = ground_pixel_size(img.crs, img.geotransform, img.rgb.shape[:2], image)
        elif img.geotransform is not None:
            mpp = grid_pixel_size(img.geotransform, image)  # a rotated grid's too (as read_map takes it)
            source += f"; meters_per_pixel {mpp:g} from a geotransform without a CRS"
        else:
            mpp = 1.0
            source += "; meters_per_pixel 1.0 assumed (not georeferenced, no --mpp)"
    elif img.geotransform is not None and img.crs:
        # the map keeps the image's georeference, and the localizer holds the two to agree (within 2 %)
        g = ground_pixel_size(img.crs, img.geotransform, img.rgb.shape[:2], image)
        if abs(g - mpp) > 0.02 * g:
            raise FormatError(f"{mpp_name} {mpp:g}: {image} is georeferenced at {g:.4g} m/px on the ground; leave {mpp_name} out "
                              "(the map takes the image's scale) or resample the image (e.g. gdalwarp -tr)")
    if not mpp > 0:
        raise ValueError(f"{mpp_name} {mpp}: expected a positive number of metres per pixel")
    labels = sliding_window_labels(img.rgb, eng.logits, len(eng.classes), crop, stride, batch, progress)
    if img.valid is not None:  # no data is no class: unknown (255), not whatever the net makes of black
        labels[~img.valid] = IGNORE
        source += f"; {int((~img.valid).sum())} nodata pixels of the image left unknown (255)"
    smap = SemanticMap(labels, float(mpp), tuple(eng.classes), img.crs, img.geotransform)
    write_map(out, smap, extra={"source": source})
    H, W = labels.shape
    n = len(window_starts(H, min(crop, H), stride)) * len(window_starts(W, min(crop, W), stride))
    return SegmentMapResult(str(out), (H, W), list(eng.classes), n, time.perf_counter() - t0, img.geotransform is not None,
                            float(mpp), source.partition("; ")[2])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, type=Path,
                   help="satellite seg checkpoint folder (e.g. the U-Net), or its model.safetensors")
    p.add_argument("--image", required=True, type=Path, help="satellite image: PNG, JPG or GeoTIFF (.tif)")
    p.add_argument("--out", required=True, type=out_path, help="map to write: MAP.png (+ MAP.yaml) or MAP.tif")
    p.add_argument("--mpp", type=positive_float, default=None,
                   help="metres per pixel (default: the GeoTIFF's ground pixel size at the image centre, else 1.0; "
                        "given for a georeferenced image, it must agree with that within 2 %%; in a geographic (degree) CRS "
                        "the pixels must be square on the ground: reproject it to UTM otherwise)")
    p.add_argument("--crop", type=int_at_least(32, "a window of at least the nets' padding unit"), default=512,
                   help="window side in pixels, at least 32 (default 512)")
    p.add_argument("--stride", type=positive_int, default=None,
                   help="step between windows, at most --crop (default 3/4 of --crop: 384 for 512)")
    p.add_argument("--batch", type=positive_int, default=2, help="windows per inference batch (default 2)")
    p.add_argument("--backend", choices=["torch", "onnx"], default="torch",
                   help="inference backend (default torch: nothing written into the checkpoint; onnx is faster on CPU, "
                        "benchmarks/results/pipeline_segment_map.md, after a one-time export into CHECKPOINT/onnx/, "
                        "and is what swapf run uses by default)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto", help="default: CUDA when present")
    p.add_argument("--threads", type=positive_int, default=None, help="CPU threads for inference")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    stride = args.stride if args.stride is not None else max(1, args.crop * 3 // 4)
    r = segment_map(args.checkpoint, args.image, args.out, args.mpp, args.crop, stride, args.batch, args.backend,
                    args.device, args.threads, progress=not args.no_progress)
    geo = "georeferenced" if r.georeferenced else "not georeferenced"
    print(f"segment-map: {r.shape[1]}x{r.shape[0]} map ({', '.join(r.classes)}; {geo}) from {r.windows} window(s) "
          f"-> {r.out} ({r.seconds:.1f} s), {r.meters_per_pixel:.4g} m/px")
    if r.mpp_note:
        print(f"segment-map: note: {r.mpp_note}", file=sys.stderr)
    return 0
