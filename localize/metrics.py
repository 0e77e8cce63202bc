"""Localization metrics (importable, used by the CLI, the pipeline and the benchmarks).

Errors are reported over the frames from the first convergence on (the filter's own claim, never
the ground truth's); Recall@10m is reported over those frames and over all frames.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from localize.estimate import CHI2_2DOF_95
from localize.formats import Trajectory, wrap_angle


def align(est: Trajectory, gt: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Indices into est and gt of the frames both have. Both must list their frames in increasing order,
    each once (as their readers ensure): a duplicate would be scored once, silently, and the first
    convergence is taken in row order."""
    for name, tr in (("estimate", est), ("ground truth", gt)):
        f = np.asarray(tr.frame)
        if f.size > 1 and np.any(np.diff(f) <= 0):
            i = int(np.argmax(np.diff(f) <= 0))
            raise ValueError(f"{name}: frame {int(f[i + 1])} follows frame {int(f[i])}; expected frame numbers in "
                             "increasing order, each once")
    common, ie, ig = np.intersect1d(est.frame, gt.frame, return_indices=True)
    if common.size == 0:
        raise ValueError("estimate and ground truth share no frame index")
    return ie, ig


def compute_metrics(est: Trajectory, gt: Trajectory, covariances: Optional[np.ndarray] = None,
                    recall_m: float = 10.0, wrong_m: float = 50.0) -> dict:
    """RMSE, median, Recall@10m, convergence frame/time, yaw and altitude error, converged fraction.

    Frames without an estimate (NaN position) are left out of every statistic and counted in
    ``frames_without_estimate``.

    recall_m : the Recall radius (10 m); wrong_m : a converged frame farther off than this (50 m) counts as
    confidently wrong (``converged_wrong_fraction``).
    covariances : optional (T, >=2, >=2) per-frame covariance of the estimate; gives the fraction of
    converged frames whose truth lies in the 95 % ellipse (``ellipse95_coverage``).
    """
    ie, ig = align(est, gt)
    bad_gt = ~(np.isfinite(gt.x[ig]) & np.isfinite(gt.y[ig]))
    if bad_gt.any():
        raise ValueError(f"ground truth: frame {int(gt.frame[ig][np.argmax(bad_gt)])} has no finite x, y; expected a "
                         "position on every frame it lists")
    # a frame without an estimate (NaN: never stepped, e.g. a batch given only some frames) has no error
    # to count: left out of every statistic, and counted, instead of turning the RMSE into NaN
    has = np.isfinite(est.x[ie]) & np.isfinite(est.y[ie])
    missing = int((~has).sum())
    ie, ig = ie[has], ig[has]
    if ie.size == 0:
        raise ValueError(f"no frame has both an estimate and ground truth ({missing} frames in common have no "
                         "estimate): nothing to score")
    ex, ey = est.x[ie], est.y[ie]
    err = np.hypot(ex - gt.x[ig], ey - gt.y[ig])
    yaw_err = np.degrees(np.abs(wrap_angle(est.yaw[ie] - gt.yaw[ig])))  # nan where either has no yaw
    alt_err = np.abs(est.alt[ie] - gt.alt[ig])
    with np.errstate(divide="ignore", invalid="ignore"):  # no true altitude (an AUV's 0): no relative error
        alt_rel = np.where(gt.alt[ig] > 0, alt_err / gt.alt[ig], np.nan)
    estimated = np.isfinite(est.x) & np.isfinite(est.y)
    # the first convergence is the filter's own, over all its frames (ground truth may start later);
    # errors count from the first frame with ground truth at or after it. A converged flag on a frame
    # without an estimate (an API caller's) claims nothing
    conv_all = (est.converged if est.converged is not None else np.ones(len(est.frame), bool)) & estimated
    conv = conv_all[ie]
    k0 = int(np.argmax(conv_all)) if conv_all.any() else None
    first = None
    if k0 is not None:
        after = np.nonzero(est.frame[ie] >= est.frame[k0])[0]
        first = int(after[0]) if after.size else None
    stepped = np.flatnonzero(estimated)
    t0 = int(stepped[0]) if stepped.size else 0
    if est.t is not None:
        tt = np.asarray(est.t, float)[estimated]
        tt_frames = np.asarray(est.frame)[estimated]
        ok = np.isfinite(tt)
        back = np.flatnonzero(np.diff(tt[ok]) <= 0)
        if back.size:
            i = back[0]
            raise ValueError(f"estimate: t {tt[ok][i + 1]:g} s at frame {int(tt_frames[ok][i + 1])} is not after t "
                             f"{tt[ok][i]:g} s at frame {int(tt_frames[ok][i])}; expected times increasing with the frames")
    out: dict = {
        "frames": int(ie.size),
        "frames_without_estimate": missing,
        "converged_fraction": float(conv.mean()),
        "recall10_all": float(np.mean(err <= recall_m)),
        "convergence_frame": None if k0 is None else int(est.frame[k0]),
        "convergence_index": first,  # into the frames both have: the first one the errors count from
        # from the filter's first step (its first frame with an estimate), not the first telemetry row
        "convergence_time_s": None if k0 is None or est.t is None else float(est.t[k0] - est.t[t0]),
    }
    if first is None:
        out.update({k: None for k in ("rmse_m", "median_m", "recall10", "yaw_rmse_deg", "alt_mae_m", "alt_rel_error",
                                      "ellipse95_coverage", "max_error_m", "converged_after_first")})
        out["converged_wrong_fraction"] = 0.0  # never converged: never confidently wrong
        return out
    s = slice(first, None)
    e = err[s]
    out.update({
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "median_m": float(np.median(e)),
        "max_error_m": float(e.max()),
        "recall10": float(np.mean(e <= recall_m)),
        "yaw_rmse_deg": _finite_mean(yaw_err[s] ** 2, math.sqrt),
        "alt_mae_m": _finite_mean(alt_err[s]),
        "alt_rel_error": _finite_mean(alt_rel[s]),
        "converged_after_first": float(conv[s].mean()),
    })
    if covariances is not None:
        if len(covariances) != len(est.frame):
            raise ValueError(f"covariances: {len(covariances)} of them for {len(est.frame)} estimated frames, expected "
                             "one per frame")
        cov = covariances[ie]
        inside = []
        for k in np.nonzero(conv)[0]:
            d = np.array([ex[k] - gt.x[ig][k], ey[k] - gt.y[ig][k]])
            c = cov[k, :2, :2]
            if np.all(np.isfinite(c)):
                try:
                    inside.append(float(d @ np.linalg.solve(c, d)) <= CHI2_2DOF_95)
                except np.linalg.LinAlgError:  # a singular covariance has no ellipse: the frame is not counted
                    pass
        out["ellipse95_coverage"] = float(np.mean(inside)) if inside else None
    # wrong confident answers: converged frames with large error
    out["converged_wrong_fraction"] = float(np.mean(err[conv] > wrong_m)) if conv.any() else 0.0
    return out


def _finite_mean(a: np.ndarray, then=float) -> Optional[float]:
    """The mean over the finite values (a frame with a position but no yaw or altitude leaves out only that
    statistic), through ``then``; None when there is none."""
    a = a[np.isfinite(a)]
    return float(then(float(a.mean()))) if a.size else None


def position_errors(est: Trajectory, gt: Trajectory) -> np.ndarray:
    ie, ig = align(est, gt)
    return np.hypot(est.x[ie] - gt.x[ig], est.y[ie] - gt.y[ig])


def format_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Markdown table; columns are (key, header, format)."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    lines = [head, sep]
    for r in rows:
        cells = []
        for key, _, fmt in columns:
            v = r.get(key)
            if v is None or (isinstance(v, float) and math.isnan(v)):
                cells.append("-")
            elif isinstance(v, str):
                cells.append(v)
            else:
                cells.append(format(v, fmt))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
