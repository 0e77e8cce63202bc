"""Run the end-to-end pipeline from a config: video -> label maps -> SWA-PF poses -> report.

Stages (each skipped when its config section and inputs are those of its last run and its outputs
exist; inputs are compared by path, size and modification time, and by content up to 8 MiB, and
the source code of the modules that compute the stage by content: :mod:`pipelines.stages`;
``--force`` redoes them all):

1. ``map``: segment ``inputs.satellite`` with the satellite model (sliding window) into
   ``OUT/map/map.png`` (+ sidecar, georeference kept), or use ``inputs.map`` as it is;
2. ``segment``: segment the video into ``OUT/labels/`` (resumable, see ``swapf segment-video``);
3. ``localize``: SWA-PF on the labels, telemetry and camera -> ``poses.csv``, ``poses.tum``,
   ``diagnostics.csv``, ``trajectory.png``, and with ground truth ``metrics.json``, ``error.png``;
   ``reference`` (only with ``reference_true_labels: true``): the same on ``inputs.gt_labels``, the
   true label frames, into ``OUT/reference_true_labels/`` (what a perfect UAV segmenter would give);
4. ``geojson``: ``poses.geojson`` (WGS84 lon/lat) when the map is georeferenced;
5. ``report``: ``report.md`` with the figures, the metrics table, warnings and stage timings.

Also in ``OUT/``: ``run.json`` (this run's stages, timings, metrics, warnings), ``config.yaml`` and
``localize_config.yaml`` (the resolved configs), ``summary.json`` (the localize stage's metrics),
``localize_input/`` (the label frames and telemetry the localizer read, when they are not the segment stage's
one to one, e.g. with a stride), ``labels_mosaic.png`` (a few video frames beside their labels),
``overlay.mp4`` with ``segment.overlay: true``.

Inputs are checked before anything runs (video opens, telemetry, camera, map and its sidecar,
checkpoint classes against the config). Telemetry longer or shorter than the video, damaged or
missing video frames: the frames both have are localized (a telemetry frame without a label frame
is a predict-only step), and each mismatch is a warning in the report.

Example::

    swapf run --config configs/pipeline/demo_dubai_tile8.yaml [--force] [key.path=value ...]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import warnings as warnings_module
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from localize.formats import (FormatError, Telemetry, atomic_write_text, check_writable, frame_name, json_text,
                              list_label_frames, narrow_fov_warning, read_camera, read_gt, read_label_png, read_map,
                              read_poses,
                              read_telemetry, sidecar_path, write_label_frame, write_telemetry)
from localize.schema import ConfigError, dump_config, to_dict
from localize.taxonomy import IGNORE, mapping_lut
from pipelines.config import PipelineConfig, load_pipeline_config
from pipelines.stages import Stage, checkpoint_files, source_hash

#: the code each stage's outputs depend on (part of its stamp: a changed module redoes the stage)
MAP_CODE = ("seg", "localize.schema", "pipelines.infer", "pipelines.segment_map", "localize.formats", "localize.taxonomy")
SEGMENT_CODE = ("seg", "localize.schema", "pipelines.infer", "pipelines.segment_video", "pipelines.video",
                "localize.formats", "localize.taxonomy")
#: pipelines.run too: it aligns the telemetry and label frames the localizer reads (align_frames)
LOCALIZE_CODE = ("localize", "pipelines.run")


def align_frames(tel: Telemetry, labels: dict[int, Path], stride: int, camera_hw: tuple[int, int], out: Path,
                 tel_path: Path, labels_dir: Path, video_last: Optional[int] = None,
                 truncated: bool = False, gap_cause: str = "damaged or missing video frames") -> tuple[Path, Path, list[str]]:
    """Make the localizer's inputs agree: returns (labels folder, telemetry file, warnings).

    Telemetry rows after the video's last frame (``video_last``, default the last label frame) are
    dropped (telemetry longer than the video, or ``truncated``: the video's decoding stopped early, which
    segment-video reports); label frames without a telemetry row are dropped (telemetry shorter, starting
    later, or with gaps); a telemetry frame with no label frame before the end (a damaged video frame, or a
    frame between two with ``stride`` > 1) gets an all-unknown label frame, which the filter treats as a
    predict-only step. When they agree already, the inputs are used as they are.
    """
    warnings: list[str] = []
    T = tel.frame
    L = np.array(sorted(labels), np.int64)
    if set(T.tolist()) == set(L.tolist()):
        import shutil

        shutil.rmtree(out / "localize_input", ignore_errors=True)  # an earlier run's, no longer what is used
        return labels_dir, tel_path, warnings
    last = int(L.max()) if video_last is None else max(int(L.max()), int(video_last))
    keep = T <= last
    tset = set(T.tolist())
    if not keep.all():
        n = int((~keep).sum())
        span = f"{n} row(s) for frames {int(T[~keep][0])}..{int(T[~keep][-1])}"
        if truncated:
            warnings.append(f"{tel_path}: {span} come after frame {last}, where the video's decoding stopped (damaged "
                            "or truncated video, reported above); those frames are not localized")
        else:
            warnings.append(f"{tel_path}: telemetry longer than the video: {span} after the video's last frame "
                            f"{last}; those frames are not localized")
    extra = [int(f) for f in L if int(f) not in tset]
    if extra:
        t0, t1 = int(T.min()), int(T.max())
        parts = [(f"{len(v)} before its first row (frame {t0})" if k == "before" else
                  f"{len(v)} after its last row (frame {t1})" if k == "after" else f"{len(v)} in gaps between its rows")
                 for k, v in (("before", [f for f in extra if f < t0]), ("after", [f for f in extra if f > t1]),
                              ("gaps", [f for f in extra if t0 < f < t1])) if v]
        short = "telemetry shorter than the video: " if all(f > t1 for f in extra) else ""
        warnings.append(f"{tel_path}: {short}no row for {len(extra)} segmented frame(s) "
                        f"{extra[:5]}{' ...' if len(extra) > 5 else ''} ({', '.join(parts)}); those frames are not "
                        "localized")
    kept = T[keep]
    if kept.size == 0 or not set(kept.tolist()) & set(L.tolist()):
        raise FormatError(f"{tel_path}: no telemetry frame has a label frame in {labels_dir} (telemetry frames "
                          f"{int(T.min())}..{int(T.max())}, label frames {int(L.min())}..{last}); expected the same frame indices")
    lset = set(L.tolist())
    gaps = [int(f) for f in kept if int(f) not in lset]
    damaged = [f for f in gaps if f % stride == 0]
    if damaged:
        warnings.append(f"{labels_dir}: {len(damaged)} telemetry frame(s) have no label frame ({gap_cause}) "
                        f"{damaged[:10]}{' ...' if len(damaged) > 10 else ''}: predict-only steps")
    d = out / "localize_input"
    lab_dir = d / "labels"
    lab_dir.mkdir(parents=True, exist_ok=True)
    for p in lab_dir.iterdir():
        if p.name.endswith(".png"):
            p.unlink()
    unknown = np.full(camera_hw, IGNORE, np.uint8)
    for f in kept.tolist():
        dst = lab_dir / frame_name(f)
        if f in lset:
            try:
                os.symlink(os.path.abspath(labels[f]), dst)
            except OSError:
                import shutil

                shutil.copyfile(labels[f], dst)
        else:
            write_label_frame(lab_dir, f, unknown)
    sel = keep
    t2 = Telemetry(tel.frame[sel], tel.t[sel], tel.vx[sel], tel.vy[sel], tel.yaw_rate[sel],
                   None if tel.alt is None else tel.alt[sel], None if tel.yaw is None else tel.yaw[sel])
    tpath = d / "telemetry.csv"
    write_telemetry(tpath, t2)
    return lab_dir, tpath, warnings


def _check_classes(ckpt: Path, expected, what: str) -> None:
    """``ckpt``: a checkpoint folder (seg.checkpoint.checkpoint_dir has checked it)."""
    from seg.checkpoint import read_classes

    from pipelines.infer import check_classes

    check_classes(ckpt, read_classes(ckpt), expected, what)


def _unfinished_training(ckpt: Path, what: str) -> Optional[str]:
    """A warning when ``ckpt``'s training stopped before its schedule ended (``metrics.json``'s
    ``stopped_early``, e.g. cut by ``trainer.max_time`` on a slow CPU), else None."""
    try:
        metrics = json.loads((ckpt / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    stopped = metrics.get("stopped_early") if isinstance(metrics, dict) else None
    if not stopped:
        return None
    return (f"{ckpt}: the {what} was trained only part of its schedule ({stopped}), so its output is "
            "poorer than a finished run's; train it for longer (a later trainer.max_time: swapf train --resume continues it)")


def _without(d: dict, *keys: str) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


def _localize_stage(name: str, out: Path, res_dir: Path, inputs: list, map_path: Path, labels: Path, tel_path: Path,
                    cam_path: Path, cfg: PipelineConfig, with_gt: bool, force: bool, progress: bool,
                    log: Callable[[str], None], what: str, loc_cfg=None, extra: Optional[dict] = None) -> tuple[Stage, dict]:
    """SWA-PF on ``labels`` into ``res_dir`` as the stage ``name`` (stamped in ``out``), unless up to date.
    ``loc_cfg``: the localizer's config (default ``cfg.localize``); ``extra``: more parameters it depends on."""
    from localize.swapf.files import localize_from_files

    loc_cfg = loc_cfg or cfg.localize

    outs = [res_dir / n for n in ("poses.csv", "poses.tum", "diagnostics.csv", "summary.json", "localize_config.yaml")]
    outs += [res_dir / n for n, want in (("trajectory.png", cfg.plots), ("metrics.json", with_gt),
                                          ("error.png", cfg.plots and with_gt)) if want]
    # the map and label paths are parameters too: switching to another (older) file must redo the stage
    st = Stage(name, inputs, outs, {"localize": to_dict(loc_cfg), "seed": cfg.seed, "plots": cfg.plots,
                                    "gt": cfg.inputs.gt, "map": str(map_path), "labels": str(labels),
                                    "code": source_hash(*LOCALIZE_CODE), **(extra or {})})
    if not force and st.up_to_date(out):
        st.status = "skipped"
        return st, json.loads((res_dir / "summary.json").read_text(encoding="utf-8"))
    log(f"[run] {name}: SWA-PF on {what}")
    st.start(out)
    said: list[str] = []
    # the localizer's warnings (e.g. the track search off without an alt column) go to the report, and into
    # summary.json, so that a later run that skips this stage reports them too; a library's are shown as
    # they would have been; when the run fails they are printed, not lost with it
    with warnings_module.catch_warnings(record=True) as caught:
        warnings_module.simplefilter("always")
        try:
            summary = localize_from_files(map_path, labels, tel_path, cam_path, res_dir, loc_cfg, gt_path=cfg.inputs.gt,
                                          seed=cfg.seed, progress=progress, plots=cfg.plots,
                                          config_name="localize_config.yaml", geojson=False, warn=said.append,
                                          plot_title="SWA-PF on the true label frames (reference)" if name == "reference"
                                          else "SWA-PF on the segmented frames")
        except BaseException:
            for m in dict.fromkeys(said + [str(w.message) for w in caught if _ours(w)]):
                print(f"warning: {m}", file=sys.stderr)
            raise
    for w in caught:
        if _ours(w):
            said.append(str(w.message))
        else:  # a library's: as it would have been shown
            warnings_module.warn_explicit(w.message, w.category, w.filename, w.lineno)
    summary["warnings"] = list(dict.fromkeys(said))
    atomic_write_text(res_dir / "summary.json", json_text(summary) + "\n")
    _finish(st, out)
    return st, summary


def _ours(w: warnings_module.WarningMessage) -> bool:
    """Whether a caught warning is swapf's own (a UserWarning raised in localize/ or pipelines/), which
    the report gathers, rather than a library's."""
    import localize

    if not issubclass(w.category, UserWarning):
        return False
    here = Path(w.filename).resolve()
    return any(here.is_relative_to(Path(m.__file__).resolve().parent) for m in (localize, sys.modules["pipelines"]))


def _frames_text(tel_used: Path, n_labels: int) -> str:
    """What the localize stage's progress line says it runs on: the frames of the telemetry it is given (as
    many as poses.csv gets), and the number of label frames when that differs."""
    n = len(read_telemetry(tel_used).frame)
    return f"{n} frame(s)" + ("" if n == n_labels else f" (of {n_labels} label frame(s))")


def localizer_config(cfg: PipelineConfig):
    """(localizer config, extra stage inputs, warning or None): with ``segment.class_reliability``, the
    localizer weighs each map class by the UAV checkpoint's validation precision (its ``confusion.csv``),
    unless ``localize.observation`` sets a reliability of its own. The true-label reference uses
    :func:`reference_config` instead: true labels are right."""
    oc = cfg.localize.observation
    path = Path(cfg.segment.checkpoint) / "confusion.csv"
    if oc.confusion:  # the user's own confusion file: an input of the stage (an edit redoes it)
        return cfg.localize, [Path(oc.confusion)], None
    if not cfg.segment.class_reliability or oc.class_reliability:
        return cfg.localize, [], None
    if not path.is_file():
        return cfg.localize, [], (f"segment.class_reliability: {path} not found (a checkpoint trained without "
                                  "validation): the localizer takes every class of its labels as reliable")
    return replace(cfg.localize, observation=replace(oc, confusion=str(path))), [path], None


def _localize_error(msg: str, where: str, cfg: PipelineConfig, loc_cfg) -> str:
    """A localizer check's error as the pipeline config spells it: a key of the localizer config gets the
    ``localize.`` prefix; a confusion file taken from the UAV checkpoint (``segment.class_reliability``)
    is named as that, not as a key the user never set."""
    import dataclasses

    from localize.swapf.config import LocalizeConfig

    key = msg.split(":", 1)[0]
    conf = loc_cfg.observation.confusion
    if conf and not cfg.localize.observation.confusion and (key == "observation.confusion" or key == str(conf)):
        rest = msg.split(":", 1)[1].strip() if key == "observation.confusion" else msg
        return (f"{where}: segment.class_reliability: the UAV checkpoint's confusion matrix: {rest}; retrain or "
                "re-evaluate the checkpoint, or set segment.class_reliability: false")
    sections = {f.name for f in dataclasses.fields(LocalizeConfig)}
    if re.fullmatch(r"[a-z_]+(\.[a-z_0-9]+)*", key) and key.split(".")[0] in sections:
        return f"{where}: localize.{msg}"
    return f"{where} (the localize section): {msg}"


def _map_source(map_path: Path) -> str:
    """The ``source`` a map's sidecar records (how segment-map chose its scale), or ''."""
    from localize.schema import read_yaml

    try:
        data = read_yaml(sidecar_path(map_path))
    except (OSError, ValueError):
        return ""
    return str(data.get("source", "")) if isinstance(data, dict) else ""


def reference_config(cfg: PipelineConfig):
    """The true-label reference's localizer config: ``cfg.localize`` without any class reliability (a
    confusion file or reliabilities of the UAV segmenter's): true labels are right."""
    oc = cfg.localize.observation
    return replace(cfg.localize, observation=replace(oc, confusion=None, class_reliability={}))


def _check_true_labels(folder: Path, n_classes: int, shape: tuple[int, int]) -> None:
    """Every true label frame readable, of the camera's size, with known class ids (inputs.gt_labels)."""
    if not folder.is_dir():
        raise FormatError(f"{folder}: inputs.gt_labels is not a folder of label frames")
    for _, path in sorted(list_label_frames(folder).items()):
        lab = read_label_png(path, n_classes)
        if lab.shape != shape:
            raise FormatError(f"{path}: true label frame is {lab.shape[1]}x{lab.shape[0]}, expected the camera's "
                              f"{shape[1]}x{shape[0]} (inputs.gt_labels)")


#: what ``swapf run`` writes under ``out_dir``: folders it fills and files it replaces
OUT_FOLDERS = ("labels", "localize_input", "reference_true_labels", ".stages")
OUT_FILES = ("config.yaml", "localize_config.yaml", "poses.csv", "poses.tum", "poses.geojson", "diagnostics.csv",
             "summary.json", "metrics.json", "run.json", "report.md", "trajectory.png", "error.png", "overlay.mp4",
             "labels_mosaic.png")


def gdal_sidecars(image: Path) -> list[Path]:
    """The files beside a GeoTIFF that GDAL reads with it (its .aux.xml, a world file): georeference and
    nodata may come from them, so an edit of one must redo the stages that read the image."""
    if image.suffix.lower() not in (".tif", ".tiff"):
        return []
    found = [image.with_name(image.name + ".aux.xml")]
    found += [image.with_suffix(s) for s in (".tfw", ".tifw", ".wld")]
    return [p for p in found if p.is_file()]


def _finish(st: Stage, out: Path) -> None:
    """Stamp a stage that replaced its outputs, and drop the last run's report.md and run.json: they describe
    the outputs as they were, and if a later stage fails they would stay beside the new ones (the end of
    the run writes both again). A staged stage that fails replaces nothing, so the report stays with the
    outputs it describes; the segment stage works in place (it resumes), so it drops them as it starts."""
    st.finish(out)
    _drop_report(out)


def _drop_report(out: Path) -> None:
    for name in ("report.md", "run.json"):
        (out / name).unlink(missing_ok=True)


def _drop_frames_changed_since(stamp_path: Path, labels_dir: Path) -> None:
    """Before a segment stage resumes where its last run finished (a stamp): delete the label frames (and
    their previews) that are not as that run stamped them, e.g. frames copied in from elsewhere, which
    the resume would otherwise keep as done and stamp as its own. No stamp (an interrupted run): all
    complete frames are the run's own."""
    try:
        stamp = json.loads(stamp_path.read_text(encoding="utf-8"))
        # by place in the folder (a label or a preview, and its name): out_dir spelt another way is one folder
        stamped = {(Path(k).parent.name == "preview", Path(k).name): v
                   for k, v in zip(stamp["outputs"], stamp["output_prints"])}
    except (OSError, ValueError, KeyError, TypeError):
        return
    from localize.formats import _FRAME_RE

    for folder in (labels_dir, labels_dir / "preview"):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if not _FRAME_RE.match(p.name):
                continue
            st = p.stat()
            if stamped.get((folder.name == "preview", p.name)) != [st.st_size, st.st_mtime_ns]:
                p.unlink()
                (labels_dir / "preview" / p.name).unlink(missing_ok=True)


#: what the map stage writes into OUT/map (segment-map's map, its sidecar and the GIS side files)
MAP_FILES = ("map.png", "map.yaml", "map.pgw", "map.png.aux.xml")


def _remove_segmented_map(folder: Path) -> None:
    """An earlier run's segmented map out of ``folder``: only the files the map stage writes (and its killed
    writes' temp files); the folder itself when nothing else is left in it. Other files stay."""
    for name in MAP_FILES:
        (folder / name).unlink(missing_ok=True)
    for stale in folder.glob(".map.*.tmp"):
        stale.unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:  # not empty: someone else's files
        pass


def _check_inputs_outside_outputs(cfg: PipelineConfig, out: Path, where: str) -> None:
    """No input may be a file the run writes, or lie in a folder it fills (``out_dir=`` the flight's own
    folder would replace its true label frames with the segmenter's, and score the segmenter against itself)."""
    o = out.resolve()
    # resolved: a symlinked OUT/labels pointing at an input folder is that folder
    folders = [(o / f).resolve() for f in OUT_FOLDERS]
    # OUT/map too with a ready map: the run removes an earlier run's segmented map from there (a ready map reused
    # from OUT/map/map.png was deleted with everything beside it, then not found)
    folders.append((o / "map").resolve())
    files = {(o / n).resolve() for n in OUT_FILES}
    named = [(f"inputs.{key}", getattr(cfg.inputs, key))
             for key in ("video", "telemetry", "camera", "map", "satellite", "gt", "gt_labels", "gt_map")]
    if cfg.inputs.map is not None:  # the ready map's sidecar (OUT/config.png's would be OUT/config.yaml)
        named.append(("inputs.map (its sidecar)", str(sidecar_path(cfg.inputs.map))))
    if cfg.localize.observation.confusion:
        named.append(("localize.observation.confusion", cfg.localize.observation.confusion))
    for key, value in named:
        if value is None:
            continue
        p = Path(value).resolve()
        hit = next((f for f in folders if p == f or f in p.parents), None)
        if p == o:  # the run's own folder: it writes files into it, and its reference stage would read them
            hit = o
        if hit is not None or p in files:
            raise FormatError(f"{where}: {key}: {value} is {'in ' + str(hit) if hit else 'a file'} that this run "
                              f"writes (out_dir {out}); expected inputs outside the run's outputs: choose another out_dir")
    # label frames in OUT/labels that no segment-video run wrote (no segment.json beside them), e.g. a flight's
    # true labels when out_dir is the flight's folder and inputs.gt_labels is not set: the segment stage
    # would delete them
    from pipelines.segment_video import META

    labels = o / "labels"
    if labels.is_dir() and not (labels / META).is_file():
        try:
            frames = list_label_frames(labels)
        except FormatError:
            frames = {}
        if frames:
            raise FormatError(f"{where}: out_dir {out}: {labels} holds {len(frames)} label frame(s) but no {META}, so "
                              "no segment-video run wrote them (a flight's true label frames?); this run would replace "
                              "them with the segmenter's: choose another out_dir, or move them away")


def run_pipeline(cfg: PipelineConfig, config_path: Optional[str] = None, force: bool = False, progress: bool = True,
                 log: Callable[[str], None] = print) -> dict:
    """Run (or bring up to date) every stage of ``cfg``; returns the result that is also written to
    ``OUT/run.json`` (stages, timings, metrics, warnings)."""
    from localize.geojson import is_georeferenced
    from localize.swapf.localizer import start_position
    from pipelines.video import probe_video

    t_all = time.perf_counter()
    out = Path(cfg.out_dir)
    inp = cfg.inputs
    warnings: list[str] = []
    # ---- check every input before any long stage
    where = config_path or "the config"
    for key in ("video", "telemetry", "camera", "map", "satellite", "gt", "gt_labels", "gt_map"):
        value = getattr(inp, key)
        if value is not None and not Path(value).exists():
            rel = "" if Path(value).is_absolute() else f" (a relative path is read from the current folder, {Path.cwd()})"
            raise FormatError(f"{where}: inputs.{key}: {value} not found{rel}")
    video, tel_path, cam_path = Path(inp.video), Path(inp.telemetry), Path(inp.camera)
    info = probe_video(video)
    tel = read_telemetry(tel_path)
    cam = read_camera(cam_path)
    gt = read_gt(inp.gt) if inp.gt else None
    if gt is not None:
        from localize.swapf.files import check_gt_frames

        check_gt_frames(inp.gt, gt, tel.frame, log=warnings.append)
    gt_map = None
    if inp.gt_map:
        try:
            gt_map = read_map(inp.gt_map)
        except FormatError as e:
            raise FormatError(f"{e} (inputs.gt_map: the true map that scores the segmented one)") from e
    from seg.checkpoint import checkpoint_dir

    # a checkpoint given by its model.safetensors stands for its folder (what every stage reads)
    cfg.segment.checkpoint = str(checkpoint_dir(cfg.segment.checkpoint, f"{where}: segment.checkpoint"))
    if inp.map is None and cfg.map_segment.checkpoint is not None:
        cfg.map_segment.checkpoint = str(checkpoint_dir(cfg.map_segment.checkpoint, f"{where}: map_segment.checkpoint"))
    _check_classes(Path(cfg.segment.checkpoint), cfg.segment.classes, f"segment.classes in {config_path or 'the config'}")
    checkpoints = [(Path(cfg.segment.checkpoint), "UAV segmenter")]
    if inp.map is not None:
        map_path = Path(inp.map)
        smap = read_map(map_path)
        start_position(smap, cfg.localize.init, f"{where}: localize.init")  # a start prior off this map: now, not after the video
    else:
        _check_classes(Path(cfg.map_segment.checkpoint), cfg.map_segment.classes,
                       f"map_segment.classes in {config_path or 'the config'}")
        sat = Path(inp.satellite)
        if not sat.is_file():
            raise FormatError(f"{sat}: satellite image not found (inputs.satellite)")
        map_path = out / "map" / "map.png"
        smap = None
        checkpoints.append((Path(cfg.map_segment.checkpoint), "map segmenter"))
    warnings.extend(w for w in (_unfinished_training(c, what) for c, what in checkpoints) if w)
    size = tuple(cfg.segment.size) if cfg.segment.size else (cam.width, cam.height)
    if size != (cam.width, cam.height):
        raise ValueError(f"segment.size {list(size)} differs from {cam_path} ({cam.width}x{cam.height}); the label "
                         "frames must have the camera's size (camera.yaml describes the label frames)")
    narrow = narrow_fov_warning(cam.hfov_deg, str(cam_path))
    if narrow:
        warnings.append(narrow)
    if info.width and info.height and abs(info.width / info.height - cam.width / cam.height) > 0.02:
        warnings.append(f"{video}: frames are {info.width}x{info.height} but {cam_path} says {cam.width}x{cam.height}: "
                        "the aspect ratios differ, frames are stretched to the camera's size")
    # the mapping against the map's classes (the ready map's, or those the map segmenter must predict)
    mapping_lut(cfg.segment.classes, smap.classes if smap is not None else tuple(cfg.map_segment.classes),
                cfg.localize.mapping, source=f"localize.mapping in {where} (UAV class -> map class)")
    if inp.gt_labels:  # the true label frames score the segmenter (and feed the reference run): read them all now
        _check_true_labels(Path(inp.gt_labels), len(cfg.segment.classes), (cam.height, cam.width))
    loc_cfg, conf_in, note = localizer_config(cfg)
    if loc_cfg.observation.confusion:  # the confusion file (the user's or the checkpoint's): read before anything runs
        from localize.swapf.observation import read_confusion

        try:
            read_confusion(loc_cfg.observation.confusion)
        except ValueError as e:
            raise ConfigError(_localize_error(str(e), where, cfg, loc_cfg)) from None
    check_writable(out, "out_dir")  # a read-only folder: now, not after the stages
    _check_inputs_outside_outputs(cfg, out, where)
    out.mkdir(parents=True, exist_ok=True)
    stages: list[Stage] = []
    ck_w = checkpoint_files(cfg.segment.checkpoint)

    # ---- 1. map
    st = Stage("map", [], [map_path, map_path.with_suffix(".yaml")], None)
    stages.append(st)
    if inp.satellite is not None:
        from pipelines.segment_map import segment_map

        ms = cfg.map_segment
        st.inputs = [Path(inp.satellite), *gdal_sidecars(Path(inp.satellite)), *checkpoint_files(ms.checkpoint)]
        # the stride as used (null and its default value are one setting)
        st.params = {"map_segment": {**_without(to_dict(ms), "batch", "threads", "stride"), "stride": ms.window_stride},
                     "satellite": str(inp.satellite),
                     "mpp": inp.satellite_mpp, "code": source_hash(*MAP_CODE)}
        if not force and st.up_to_date(out):
            st.status = "skipped"
        else:
            log(f"[run] map: segmenting {inp.satellite}")
            st.start(out)
            segment_map(ms.checkpoint, inp.satellite, map_path, inp.satellite_mpp, ms.crop, ms.window_stride, ms.batch, ms.backend,
                        ms.device, ms.threads, ms.classes, progress, mpp_name="inputs.satellite_mpp", section="map_segment")
            _finish(st, out)
        smap = read_map(map_path)
        start_position(smap, cfg.localize.init, f"{where}: localize.init")  # before the video is segmented
        if inp.satellite_mpp is None and not is_georeferenced(smap) and "1.0 assumed" in _map_source(map_path):
            warnings.append(f"{inp.satellite}: not georeferenced and inputs.satellite_mpp not set: the map takes "
                            "1.0 m per pixel, which the localizer's scale depends on; set inputs.satellite_mpp")
    else:
        st.status, st.note = "not needed", f"ready map {map_path}"
        if (out / "map").is_dir():  # an earlier run's segmented map: not this run's, it would pass for one
            _remove_segmented_map(out / "map")
            st.stamp_path(out).unlink(missing_ok=True)

    # the localizer's own checks against the map and telemetry (the confusion file included), before the
    # video is segmented: a bad localize setting must not wait for the segmentation
    if note:
        warnings.append(note)
    from localize.swapf.files import check_localize_inputs

    try:
        # its warning (a map smaller than a frame) is the localize stage's to give, on the telemetry it uses
        check_localize_inputs(map_path, smap, cam, tel, tel_path, loc_cfg, warn=lambda m: None)
    except FormatError:  # names its file
        raise
    except ValueError as e:
        raise ConfigError(_localize_error(str(e), where, cfg, loc_cfg)) from None

    # ---- 2. segment
    from pipelines.segment_video import META, SegmentVideoResult, segment_video

    labels_dir = out / "labels"
    sg = cfg.segment
    # batch size and threads do not change the labels, nor do the overlay and the previews (outputs of their
    # own: asking for them later redoes the stage, resuming, so the labels stay); of the camera only the size
    # matters, a parameter
    overlay = out / "overlay.mp4" if sg.overlay else None
    if overlay is None:  # an earlier run's would pass for this one's (as plots: false removes the old plots)
        (out / "overlay.mp4").unlink(missing_ok=True)
    st = Stage("segment", [video, *ck_w], [labels_dir / META],
               {"segment": _without(to_dict(sg), "batch", "threads", "overlay", "previews", "class_reliability", "size"),
                "video": str(video), "size": list(size), "code": source_hash(*SEGMENT_CODE)})
    stages.append(st)
    meta = None
    if (labels_dir / META).is_file():
        try:
            meta = json.loads((labels_dir / META).read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            meta = None
        if not isinstance(meta, dict):
            meta = None
    meta_ok = bool(meta and meta.get("complete"))

    def outputs_of(record: dict) -> list[Path]:
        """Every label frame a segment record lists is an output (a deleted one is made again, and its preview)."""
        made = [frame_name(int(k)) for k in record.get("frames", [])]
        outs = [labels_dir / META] + [labels_dir / n for n in made]
        if sg.previews:
            outs += [labels_dir / "preview" / n for n in made]
        return outs + ([overlay] if overlay is not None else [])

    if meta_ok:
        try:
            st.outputs = outputs_of(meta)
        except (TypeError, ValueError):  # a damaged record: segment afresh
            meta_ok = False
    if not force and meta_ok and st.up_to_date(out):
        st.status = "skipped"
        seg_res = meta
    else:
        key = st.key()
        # resume only a folder started with these very inputs and settings (an interrupted run); the
        # pipeline owns OUT/labels, so anything else there is stale and starts afresh
        resume = not force and meta is not None and meta.get("run_key") == key
        if resume:
            _drop_frames_changed_since(st.stamp_path(out), labels_dir)
        log(f"[run] segment: {video} -> {labels_dir}" + (" (resuming)" if resume else ""))
        st.start(out)
        _drop_report(out)  # the label frames change in place from here: a failure must not leave the old report
        r: SegmentVideoResult = segment_video(sg.checkpoint, video, labels_dir, sg.stride, size, sg.batch, sg.backend,
                                              sg.device, sg.threads, sg.previews, overlay,
                                              overwrite=not resume, expected_classes=sg.classes, progress=progress,
                                              run_key=key, section="segment")
        st.outputs = outputs_of(asdict(r))  # what the next run checks
        _finish(st, out)
        st.note = f"{r.written} segmented, {r.resumed} resumed, {r.fps:.2f} frames/s ({r.backend}, {r.device})"
        seg_res = asdict(r)
    # (segment-video's own word on a stretched aspect names its --size; the check above said it for a run)
    warnings.extend(w for w in seg_res.get("warnings", []) if "stretches them to another aspect ratio" not in w)

    # ---- 3. localize
    gt_in = [Path(inp.gt)] if inp.gt else []
    frames = list_label_frames(labels_dir)
    video_last = seg_res.get("last_frame")  # absent in a folder segmented by an older version
    lab_used, tel_used, w = align_frames(tel, frames, sg.stride, (cam.height, cam.width), out, tel_path, labels_dir,
                                         video_last if isinstance(video_last, int) and video_last >= 0 else None,
                                         truncated=seg_res.get("missing_after") is not None)
    warnings.extend(w)
    map_in = ([map_path] + ([sidecar_path(map_path)] if sidecar_path(map_path).is_file() else [])
              + gdal_sidecars(map_path))
    # the label frames and what segment.json says of them (not its timings, run key or output flags, which a
    # rerun that leaves the labels as they are changes)
    label_meta = {k: seg_res.get(k) for k in ("classes", "stride", "frames", "damaged", "missing_after", "last_frame")}
    st, summary = _localize_stage("localize", out, out, map_in + [frames[k] for k in sorted(frames)] + [tel_path, cam_path]
                                  + gt_in + conf_in, map_path, lab_used, tel_used, cam_path, cfg, gt is not None, force,
                                  progress, log, _frames_text(tel_used, len(frames)), loc_cfg, {"labels_meta": label_meta})
    if st.status == "ran":
        st.note = f"{summary['frames']} frames, median step {summary.get('median_step_ms') or 0:.1f} ms"
    warnings.extend(summary.get("warnings", []))
    stages.append(st)

    # ---- 3b. reference: the same localizer on the true label frames (an upper bound for the segmenter)
    reference = None
    if cfg.reference_true_labels:
        ref_out = out / "reference_true_labels"
        gt_lab = Path(inp.gt_labels)
        if not gt_lab.is_dir():  # checked at the start; gone since (the stages before took minutes)
            raise FormatError(f"{gt_lab}: true label folder not found (inputs.gt_labels, needed by reference_true_labels)")
        ref_lab, ref_tel, ref_w = align_frames(tel, list_label_frames(gt_lab), 1, (cam.height, cam.width), ref_out,
                                           tel_path, gt_lab, gap_cause="missing from inputs.gt_labels")
        warnings.extend(f"reference_true_labels: {m}" for m in ref_w)
        st, reference = _localize_stage("reference", out, ref_out, map_in + [gt_lab, tel_path, cam_path] + gt_in,
                                        map_path, ref_lab, ref_tel, cam_path, cfg, gt is not None, force, progress, log,
                                        f"the true label frames {gt_lab}", reference_config(cfg))
        if st.status == "ran":
            st.note = f"{reference['frames']} true label frames -> {ref_out}"
        warnings.extend(f"reference_true_labels: {m}" for m in reference.get("warnings", [])
                        if m not in summary.get("warnings", []))  # the segmented run's said it already
        stages.append(st)

    # ---- 4. geojson
    from localize.geojson import write_geojson

    st = Stage("geojson", [out / "poses.csv"] + map_in, [out / "poses.geojson"], {"gt": inp.gt, "code": source_hash(*LOCALIZE_CODE)})
    stages.append(st)
    if not is_georeferenced(smap):
        st.status, st.note = "not needed", "map not georeferenced (no crs/geotransform)"
        (out / "poses.geojson").unlink(missing_ok=True)  # an earlier run's, on a georeferenced map
    elif not force and st.up_to_date(out):
        st.status = "skipped"
    else:
        st.start(out)
        try:
            write_geojson(out / "poses.geojson", smap, read_poses(out / "poses.csv"), gt)
            _finish(st, out)
        except ImportError:  # pyproj is in the 'geo' extra: the rest of the run does not need it
            st.status, st.note = "not needed", "pyproj is not installed (pip install -e '.[geo]')"
            (out / "poses.geojson").unlink(missing_ok=True)  # an earlier run's would stand for this one's
            warnings.append(f"{map_path} is georeferenced but pyproj is not installed: no poses.geojson "
                            "(pip install -e '.[geo]')")

    # ---- 5. report
    from pipelines.report import write_report

    st = Stage("report", [], [out / "report.md"], None)
    stages.append(st)
    st.start(out)
    st.status = "ran"
    map_quality = None
    if gt_map is not None:
        from pipelines.report import map_agreement

        map_quality = map_agreement(smap, gt_map)
        if map_quality is None:
            warnings.append(f"{inp.gt_map}: inputs.gt_map is not on the satellite image's pixel grid "
                            f"({smap.labels.shape[1]}x{smap.labels.shape[0]}); the map is not scored")
    seg_quality = None
    if inp.gt_labels:
        from pipelines.report import label_agreement

        seg_quality = label_agreement(labels_dir, Path(inp.gt_labels), cfg.segment.classes)
    result = {
        "name": cfg.name, "out_dir": str(out), "config": config_path, "warnings": list(dict.fromkeys(warnings)),
        "stages": [{"stage": s.name, "status": s.status, "seconds": s.seconds, "note": s.note} for s in stages],
        "localize": summary, "reference_true_labels": reference, "segmentation": seg_quality,
        "map_quality": map_quality, "segment_video": {k: seg_res.get(k) for k in
                                                                          ("frames", "damaged", "missing_after", "fps", "backend", "device")},
        "georeferenced": is_georeferenced(smap),
    }
    from pipelines.report import label_mosaic

    label_mosaic(out / "labels_mosaic.png", video, labels_dir, cfg.segment.classes)  # decodes a few frames: timed
    st.seconds = time.perf_counter() - st._t0
    result["stages"][-1]["seconds"] = st.seconds  # up to the report's writing (run.json has the whole)
    result["total_seconds"] = time.perf_counter() - t_all
    # the resolved config with the report it describes, after every stage: a run that fails leaves the last
    # complete run's config beside its outputs
    dump_config(cfg, out / "config.yaml")
    write_report(out / "report.md", cfg, result, video, labels_dir, config_path, mosaic=False)
    st.seconds = time.perf_counter() - st._t0
    result["stages"][-1]["seconds"] = st.seconds
    result["total_seconds"] = time.perf_counter() - t_all  # the report's writing too, as its stage now holds
    atomic_write_text(out / "run.json", json.dumps(result, indent=2, default=str) + "\n")
    return result


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="pipeline config, e.g. configs/pipeline/demo_dubai_tile8.yaml")
    p.add_argument("--force", action="store_true", help="redo every stage, even those whose outputs are up to date")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. segment.backend=torch")
    p.add_argument("--set", dest="set_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="the same as a positional override (the spelling of swapf localize); repeatable")


def print_summary(result: dict, cfg: PipelineConfig) -> None:
    from localize.metrics import format_table

    from pipelines.report import METRIC_COLUMNS, STAGE_COLUMNS, produced

    print(format_table(result["stages"], STAGE_COLUMNS))
    print()
    print(format_table([result["localize"]], METRIC_COLUMNS))
    ref = result.get("reference_true_labels")
    if ref:
        print()
        print("the same localizer on the flight's true label frames (what a perfect UAV segmenter would give):")
        print(format_table([ref], METRIC_COLUMNS))
    for w in result["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    out = Path(result["out_dir"])
    mine = produced(cfg, result)
    for name in ("report.md", "trajectory.png", "error.png", "poses.csv", "poses.geojson"):
        if name in mine and (out / name).exists():
            print(f"{name}: {out / name}")


def main(args: argparse.Namespace) -> int:
    cfg = load_pipeline_config(args.config, list(args.overrides) + list(args.set_overrides))
    result = run_pipeline(cfg, args.config, force=args.force, progress=not args.no_progress)
    print_summary(result, cfg)
    return 0
