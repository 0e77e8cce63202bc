"""``report.md`` of a pipeline run: inputs, warnings, stage timings, metrics, figures.

Also: :func:`label_agreement` (per-class IoU of predicted against true label frames, for synthetic
flights), :func:`map_agreement` (the same for a segmented map against a true one) and
:func:`label_mosaic` (a few video frames beside their label maps).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from localize.formats import FormatError, SemanticMap, atomic_write_text, list_label_frames, read_label_png, write_png
from localize.metrics import format_table
from localize.taxonomy import IGNORE, colorize, palette

STAGE_COLUMNS = [("stage", "stage", ""), ("status", "status", ""), ("seconds", "seconds", ".1f"), ("note", "note", "")]
METRIC_COLUMNS = [
    ("frames", "frames", "d"), ("convergence_frame", "converged at frame", "d"), ("converged_fraction", "converged", ".1%"),
    ("rmse_m", "RMSE (m)", ".2f"), ("median_m", "median (m)", ".2f"), ("recall10", "Recall@10m", ".1%"),
    ("recall10_all", "Recall@10m (all frames)", ".1%"), ("yaw_rmse_deg", "yaw RMSE (deg)", ".2f"),
    ("alt_mae_m", "alt MAE (m)", ".2f"), ("ellipse95_coverage", "truth in 95 % ellipse", ".0%"),
    ("median_step_ms", "step (ms)", ".1f"),
]


def label_agreement(pred_dir: Path, true_dir: Path, classes: Sequence[str]) -> Optional[dict]:
    """Pixel accuracy, per-class IoU and mIoU of predicted vs true label frames (frames both have)."""
    try:
        pred, true = list_label_frames(pred_dir), list_label_frames(true_dir)
    except FormatError:  # a folder missing: nothing to score
        return None
    common = sorted(set(pred) & set(true))
    if not common:
        return None
    n = len(classes)
    cm = np.zeros((n, n), np.int64)
    scored = unlabeled = 0
    for f in common:
        p = read_label_png(pred[f], n)
        t = read_label_png(true[f], n)
        if p.shape != t.shape:
            return None
        cm += _confusion(t, p, n)
        scored, unlabeled = scored + int((t != IGNORE).sum()), unlabeled + int(((t != IGNORE) & (p == IGNORE)).sum())
    return {"frames": len(common), **_scores(cm, classes), "unlabeled": unlabeled / max(scored, 1)}


def map_agreement(pred: SemanticMap, true: SemanticMap) -> Optional[dict]:
    """Pixel accuracy, per-class IoU and mIoU of a produced semantic map against a true one (the same
    pixel grid), classes matched by name; true pixels of classes the produced map lacks are left out
    (``excluded``: their fraction of the true map's labelled pixels), and so are the pixels the produced map
    leaves unknown (its image's nodata; ``unlabeled``: their fraction of the rest). None when the grids
    differ. (``label_agreement`` gives ``unlabeled`` too.)"""
    if pred.labels.shape != true.labels.shape:
        return None
    n = len(pred.classes)
    lut = np.full(256, IGNORE, np.uint8)
    for i, c in enumerate(true.classes):
        if c in pred.classes:
            lut[i] = pred.classes.index(c)
    t = lut[true.labels]
    known = true.labels != IGNORE
    excluded = float(((t == IGNORE) & known).sum() / max(known.sum(), 1))
    unlabeled = float(((t != IGNORE) & (pred.labels == IGNORE)).sum() / max((t != IGNORE).sum(), 1))
    return {**_scores(_confusion(t, pred.labels, n), pred.classes), "excluded": excluded,
            "excluded_classes": [c for c in true.classes if c not in pred.classes], "unlabeled": unlabeled}


def unlabeled_note(scores: dict, what: str) -> str:
    """'; X % of ... left unknown by ...', or '' when the prediction labels every scored pixel."""
    u = scores.get("unlabeled") or 0.0
    return f"; {u:.1%} of the scored pixels left unknown by {what} and not counted" if u > 0 else ""


def _confusion(t: np.ndarray, p: np.ndarray, n: int) -> np.ndarray:
    """(n, n) counts [true, predicted] over the pixels both label."""
    ok = (t != IGNORE) & (p != IGNORE)
    return np.bincount(t[ok].astype(np.int64) * n + p[ok], minlength=n * n).reshape(n, n)


def _scores(cm: np.ndarray, classes: Sequence[str]) -> dict:
    inter = np.diag(cm).astype(float)
    union = cm.sum(0) + cm.sum(1) - inter
    iou = {c: (float(inter[i] / union[i]) if union[i] > 0 else None) for i, c in enumerate(classes)}
    present = [v for v in iou.values() if v is not None]
    return {"pixel_accuracy": float(inter.sum() / max(cm.sum(), 1)), "mIoU": float(np.mean(present)) if present else None,
            "iou": iou}


def label_mosaic(path: Path, video: Path, labels_dir: Path, classes: Sequence[str], n: int = 4) -> Optional[Path]:
    """Write ``n`` evenly spaced video frames (their numbers written on them) above the label maps the
    segmenter made of them, as one PNG, with the key to the colours; None if impossible (no
    label frame, a video that cannot be read), and then a mosaic of an earlier run is removed: the report
    must not show it."""
    import cv2

    from pipelines.video import VideoStream

    try:
        frames = list_label_frames(labels_dir)
        stream = VideoStream(video)
    except (ValueError, OSError):  # FormatError is a ValueError
        path.unlink(missing_ok=True)
        return None
    ks = sorted(frames)
    pick = {ks[int(i)] for i in np.linspace(0, len(ks) - 1, min(n, len(ks)))}
    tops, bottoms, labs = [], [], []
    for k, img in stream.frames(skip=lambda k: k not in pick):
        if img is None:
            continue
        lab = read_label_png(frames[k], len(classes))
        img = np.ascontiguousarray(cv2.resize(img, (lab.shape[1], lab.shape[0]), interpolation=cv2.INTER_AREA))
        for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):  # the frame number, outlined: any background
            cv2.putText(img, f"frame {k}", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, width, cv2.LINE_AA)
        tops.append(img)
        bottoms.append(colorize(lab, classes))
        labs.append(lab)
        if len(tops) == len(pick):
            break
    if not tops:
        path.unlink(missing_ok=True)
        return None
    grid = np.vstack([np.hstack(tops), np.hstack(bottoms)])
    shown = np.unique(np.concatenate([lab.ravel() for lab in labs]))
    write_png(path, np.vstack([grid, legend_strip(grid.shape[1], classes, shown)]))
    return path


def legend_strip(width: int, classes: Sequence[str], ids: Sequence[int], row: int = 22) -> np.ndarray:
    """``(h, width, 3) uint8``: a colour swatch and the name of each class id in ``ids`` (IGNORE:
    "unknown"), on white, in rows of ``row`` px: the key to a label image's colours."""
    import cv2

    pal = palette(classes)
    names = [(classes[i] if i < len(classes) else ("unknown" if i == IGNORE else f"id {i}"), pal[i]) for i in ids]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    rows, x = [[]], 6
    for name, colour in names:
        w = 14 + 4 + cv2.getTextSize(name, font, scale, 1)[0][0] + 14
        if x + w > width and rows[-1]:
            rows.append([])
            x = 6
        rows[-1].append((x, name, colour))
        x += w
    strip = np.full((row * len(rows) + 4, width, 3), 255, np.uint8)
    for r, items in enumerate(rows):
        y = 4 + r * row
        for x, name, colour in items:
            cv2.rectangle(strip, (x, y + 2), (x + 13, y + 15), tuple(int(c) for c in colour), -1)
            cv2.rectangle(strip, (x, y + 2), (x + 13, y + 15), (90, 90, 90), 1)
            cv2.putText(strip, name, (x + 18, y + 14), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def produced(cfg, result: dict) -> set[str]:
    """The output files this run's config makes (an older run's leftovers in OUT are not listed as its own)."""
    names = {"report.md", "poses.csv", "poses.tum", "diagnostics.csv", "labels/", "labels_mosaic.png"}
    with_gt = bool(cfg.inputs.gt)
    if cfg.plots:
        names |= {"trajectory.png"} | ({"error.png"} if with_gt else set())
    if with_gt:
        names.add("metrics.json")
    if result.get("georeferenced"):
        names.add("poses.geojson")
    if cfg.segment.overlay:
        names.add("overlay.mp4")
    return names


def _search_text(lc, loc: dict) -> str:
    """The track search as it ran: on, off, or asked for but off (it needs a measured altitude: an ``alt``
    column used, ``use_telemetry_alt``)."""
    if not lc.search.enabled:
        return "off"
    if loc.get("track_search") is False:
        why = ("localize.use_telemetry_alt is false" if not lc.use_telemetry_alt
               else "the telemetry has no measured altitude")
        return f"off (asked for, but it needs a measured altitude and {why}: warnings above)"
    return "on"


def _start_text(ic) -> str:
    """The start prior in the localizer line, e.g. ' from a start near x 120, y 80 m (sigma 30 m)'."""
    parts = []
    if ic.start_xy_m is not None:
        parts.append(f"x {ic.start_xy_m[0]:g}, y {ic.start_xy_m[1]:g} m")
    elif ic.start_lonlat is not None:
        parts.append(f"lon {ic.start_lonlat[0]:.6f}, lat {ic.start_lonlat[1]:.6f}")
    if parts:
        parts[0] += f" (sigma {ic.start_sigma_m:g} m)"
    if ic.start_yaw_deg is not None:
        parts.append(f"heading {ic.start_yaw_deg:g} deg (sigma {ic.start_sigma_yaw_deg:g} deg)")
    return f" from a start near {', '.join(parts)}" if parts else ""


def write_report(path: Path, cfg, result: dict, video: Path, labels_dir: Path, config_path: Optional[str],
                 mosaic: bool = True) -> Path:
    """Write ``report.md`` beside the run's outputs (figures referenced by relative paths). ``mosaic``:
    make ``labels_mosaic.png`` here (``swapf run`` makes it first, so that the report stage's time holds it)."""
    out = path.parent
    lines = [f"# swapf run: {cfg.name}", "",
             f"Config: `{config_path or '<in memory>'}` (resolved copy: `config.yaml`). "
             f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}; total {result['total_seconds']:.1f} s.", "",
             "## Inputs", "", "| input | path |", "|---|---|"]
    i = cfg.inputs
    for k in ("video", "telemetry", "camera", "gt", "map", "satellite", "gt_map", "gt_labels"):
        v = getattr(i, k)
        if v is not None:
            lines.append(f"| {k} | `{v}` |")
    lines.append(f"| segmenter | `{cfg.segment.checkpoint}` ({cfg.segment.backend}) |")
    if i.satellite is not None:
        lines.append(f"| map segmenter | `{cfg.map_segment.checkpoint}` |")
    lc = cfg.localize
    lines += ["", "Localizer: "
              f"{lc.filter.n_particles} particles ({lc.filter.population} population), {lc.sensor.likelihood} likelihood, "
              f"{lc.observation.n_samples} samples per frame, init {lc.init.mode}{_start_text(lc.init)}, track search "
              f"{_search_text(lc, result['localize'])}, seed {cfg.seed} (every setting: `config.yaml`)."]
    lines += ["", "## Warnings", ""]
    lines += [f"- {w}" for w in result["warnings"]] or ["None."]
    loc = result["localize"]
    notes = []
    if loc.get("ends_unconverged_at") is not None and loc.get("ends_withheld"):
        notes.append(f"From frame {loc['ends_unconverged_at']} to the end the look-alike test kept its confirmation, "
                     "but the labels barely fit the map there: those frames are reported not converged.")
    elif loc.get("ends_unconverged_at") is not None:
        notes.append(f"The estimate lost its confirmation at frame {loc['ends_unconverged_at']} and ends the flight "
                     "unconverged (`diagnostics.csv`: `converged`, `evidence`).")
    if loc.get("frames_withheld"):
        notes.append(f"{loc['frames_withheld']} frames the look-alike test confirmed are reported not converged: the "
                     "labels barely fit the map there, so the pose may be wrong (`diagnostics.csv`: "
                     "`label_fit_withheld`, `label_fit`; `localize.convergence.label_fit_withhold`).")
    coef, rel = loc.get("class_coefficients") or {}, loc.get("class_reliability") or {}
    alpha, user_rel = lc.observation.class_alpha, lc.observation.class_reliability

    def why_nothing(c: str) -> Optional[str]:  # whose setting made class c weigh nothing
        if alpha.get(c) == 0:
            return "`localize.observation.class_alpha` sets {them} to 0"
        if rel.get(c) != 0:
            return None
        if user_rel.get(c) == 0:
            return "`localize.observation.class_reliability` sets {them} to 0"
        return "the UAV segmenter's predictions of {them} are never right on its validation set (class reliability below)"

    causes: dict[str, list[str]] = {}
    for c in (c for c, a in coef.items() if a == 0):
        why = why_nothing(c)
        if why:
            causes.setdefault(why, []).append(c)
    for why, names in causes.items():
        many = len(names) > 1
        notes.append(f"Map class{'es' if many else ''} {', '.join(names)} weigh{'' if many else 's'} nothing: "
                     + why.format(them="them" if many else "it") + ".")
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    lines += ["", "## Stages", "", format_table(result["stages"], STAGE_COLUMNS), "",
              "A stage is skipped when its config section and its inputs (path, size, modification time) are those "
              "of its last run and its outputs exist (the seconds are then those of the run that made them); "
              "`swapf run --force` redoes it.", "",
              "## Localization", "", format_table([result["localize"]], METRIC_COLUMNS), "",
              "Errors count from the first frame the filter declares converged (its own claim, never the truth's); "
              "Recall@10m (all frames) counts every frame. 'converged': the share of the frames the filter claims converged (confirmed, and not withheld for labels that barely fit); "
              "'truth in 95 % ellipse': of those, the share whose truth lies in the estimate's 95 % ellipse. "
              + (f"First convergence after {loc['convergence_time_s']:.1f} s. "
                 if loc.get("convergence_time_s") is not None else "")
              + ("`metrics.json` holds every figure (README, 'File formats')." if cfg.inputs.gt else "")]
    if result["localize"].get("rmse_m") is None and cfg.inputs.gt:
        lines += ["", "**The filter never declared convergence on this flight.**"]
    rel = result["localize"].get("class_reliability")
    if rel:
        coef = result["localize"].get("class_coefficients", {})
        lines += ["", "Class reliability (the share of the UAV segmenter's predictions of each map class that are "
                  "right on its validation set, `localize.observation.confusion`) and the weight it gives that "
                  "class's samples: " + ", ".join(f"{c} {p:.0%} -> {coef.get(c, float('nan')):.2f}" for c, p in rel.items())
                  + ". A frame of unreliable classes weighs less, so confirming a pose takes more frames."]
    ref = result.get("reference_true_labels")
    if ref:
        lines += ["", "## Reference: the same localizer on the true label frames", "",
                  format_table([ref], METRIC_COLUMNS), "",
                  "What a perfect UAV segmenter would give on this flight (same map, telemetry, config and seed; "
                  "`reference_true_labels/` holds its poses and plots): the gap to the table above is the "
                  "segmenter's share of the error."
                  + (" Here the map is itself segmented (`inputs.satellite`): its own errors stay, and true labels "
                     "can fit it worse than the segmenter's, whose errors resemble the map's."
                     if cfg.inputs.satellite else "")]
    mq = result.get("map_quality")
    if mq:
        gone = (f"; {mq['excluded']:.1%} of the true map ({', '.join(mq['excluded_classes'])}) has no class in it and is "
                "left out" if mq["excluded_classes"] else "")
        lines += ["", "## The semantic map against the true map", "",
                  f"`{cfg.inputs.gt_map}` against the map segmented from `{cfg.inputs.satellite}`: pixel accuracy "
                  f"{mq['pixel_accuracy']:.1%}, mIoU {mq['mIoU']:.3f}{gone}{unlabeled_note(mq, 'the segmented map')}.",
                  "",
                  "| class | IoU |", "|---|---|"]
        lines += [f"| {c} | {'-' if v is None else f'{v:.3f}'} |" for c, v in mq["iou"].items()]
    sq = result.get("segmentation")
    if sq:
        lines += ["", "## Segmentation against the true label frames", "",
                  f"{sq['frames']} frames: pixel accuracy {sq['pixel_accuracy']:.1%}, mIoU {sq['mIoU']:.3f} "
                  f"(classes present in the truth or the prediction){unlabeled_note(sq, 'the segmenter')}.", "",
                  "| class | IoU |", "|---|---|"]
        lines += [f"| {c} | {'-' if v is None else f'{v:.3f}'} |" for c, v in sq["iou"].items()]
    lines += ["", "## Figures", ""]
    if mosaic:
        label_mosaic(out / "labels_mosaic.png", video, labels_dir, cfg.segment.classes)
    mine = produced(cfg, result)
    for name, title in (("trajectory.png", "Trajectory (map, truth, estimate, particle clouds)"),
                        ("error.png", "Errors over time"),
                        ("labels_mosaic.png", "Video frames and the segmenter's label maps of them")):
        if name in mine and (out / name).exists():
            lines += [f"### {title}", "", f"![{name}]({name})", ""]
    outputs = [n for n in ("poses.csv", "poses.tum", "poses.geojson", "diagnostics.csv", "metrics.json", "overlay.mp4",
                           "labels/", "trajectory.png", "error.png", "labels_mosaic.png") if n in mine and (out / n).exists()]
    this_run = ["config.yaml", "localize_config.yaml", "summary.json"]  # written by every run
    this_run += (["map/"] if cfg.inputs.satellite is not None else []) + (
        ["reference_true_labels/"] if cfg.reference_true_labels else [])  # not an earlier run's leftovers
    outputs += [n for n in this_run if (out / n.rstrip("/")).exists()] + ["run.json"]  # run.json: right after this
    lines += ["## Outputs", ""] + [f"- `{n}`" for n in outputs] + [""]
    atomic_write_text(path, "\n".join(lines))
    return path
