"""Figures of a localization run: the trajectory over the map, and the errors over time."""

from __future__ import annotations

from typing import Optional

import numpy as np

from localize.formats import SemanticMap, Trajectory, atomic_write_bytes, wrap_angle
from localize.taxonomy import IGNORE, palette


def _save(fig, path) -> None:
    import io

    from matplotlib.legend import Legend

    buf = io.BytesIO()
    # every legend inside the tight box, also one kept with add_artist beside the axes' own (left out otherwise)
    legends = [c for ax in fig.axes for c in ax.get_children() if isinstance(c, Legend)]
    fig.savefig(buf, format="png", dpi=150, bbox_inches="tight", bbox_extra_artists=legends)
    atomic_write_bytes(path, buf.getvalue())


#: particle-cloud colours: Okabe-Ito (colour-blind safe), none of them a map class's
CLOUD_COLORS = ("#D55E00", "#009E73", "#CC79A7", "#000000", "#E69F00", "#56B4E9")
ESTIMATE_COLOR = "#0072B2"


def plot_trajectory(path, smap: SemanticMap, est: Trajectory, gt: Optional[Trajectory] = None,
                    snapshots: Optional[dict] = None, max_side: int = 1600, title: str = "SWA-PF trajectory") -> None:
    """Map (colourized), ground truth, estimate (converged frames solid) and particle clouds."""
    from matplotlib.figure import Figure  # not pyplot: a notebook's backend and figures are left alone

    h, w = smap.labels.shape
    step = max(1, int(np.ceil(max(h, w) / max_side)))
    # each shown cell takes the class of its block's centre pixel (the last, partial block: its own centre
    # too): a block's first pixel would shift the map by (step - 1) / 2 pixels right and down
    def centres(n: int) -> np.ndarray:
        start = np.arange(0, n, step)
        return (start + np.minimum(start + step, n) - 1) // 2

    small = smap.labels[np.ix_(centres(h), centres(w))]
    pal = palette(smap.classes)
    mpp = smap.meters_per_pixel
    # the map's aspect, within 1:4 and 5:2 (a 2 x 40 km corridor made a 200-inch-tall figure); the legends
    # sit outside the map, beside it, so they never hide the track
    fig = Figure(figsize=(10, 10 * float(np.clip(h / w, 0.25, 2.5)) + 0.5))
    ax = fig.subplots()
    # each shown cell stands for step x step map pixels (the last row / column may stand for fewer: drawn
    # at full size, so the map's features stay in place; the axes below end at the map's true edge)
    ax.imshow(pal[small], extent=(0, small.shape[1] * step * mpp, small.shape[0] * step * mpp, 0), alpha=MAP_ALPHA,
              interpolation="nearest")
    if snapshots:
        for i, (frame, pts) in enumerate(sorted(snapshots.items())):
            ax.scatter(pts[:, 0], pts[:, 1], s=2, color=CLOUD_COLORS[i % len(CLOUD_COLORS)], alpha=0.6,
                       label=f"particles @ frame {frame}")
    one = {"marker": "o", "ms": 3} if len(est) < 2 else {}  # a line of one point is not drawn: a marker is
    if gt is not None:
        ax.plot(gt.x, gt.y, "-", color="black", lw=2, label="ground truth", **({"marker": "o", "ms": 4} if len(gt) < 2 else {}))
    start = gt if gt is not None and len(gt) else est
    if len(start):  # where the flight begins: the direction of travel is not otherwise drawn
        ax.plot(start.x[:1], start.y[:1], "^", color="black", mfc="white", ms=7, mew=1.5, label="start")
    conv = np.asarray(est.converged if est.converged is not None else np.ones(len(est), bool), bool)
    ax.plot(est.x, est.y, ":", color=ESTIMATE_COLOR, lw=1, alpha=0.7, label="estimate (not converged)", **one)
    xs = np.where(conv, est.x, np.nan)
    ys = np.where(conv, est.y, np.nan)
    ax.plot(xs, ys, "-", color=ESTIMATE_COLOR, lw=1.6, label="estimate (converged)", **one)
    prev, nxt = np.r_[False, conv[:-1]], np.r_[conv[1:], False]
    alone = conv & ~prev & ~nxt  # a converged frame between unconverged ones: no line segment, so a dot
    if alone.any() and len(est) >= 2:
        ax.plot(est.x[alone], est.y[alone], "o", color=ESTIMATE_COLOR, ms=3)
    ax.set_xlim(0, w * mpp)
    ax.set_ylim(h * mpp, 0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    # one legend beside the map: the lines, then the map's classes (two legends overlapped on a wide strip)
    handles, labels = ax.get_legend_handles_labels()
    classes = _class_handles(small, smap.classes, pal)
    if classes:
        from matplotlib.patches import Patch

        handles += [Patch(visible=False)] + classes
        labels += ["map class:"] + [h.get_label() for h in classes]
    lines = ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
                      markerscale=4)  # the scale is for the particles' dots
    for handle, text in zip(lines.legend_handles, lines.get_texts()):
        if text.get_text() == "start":
            handle.set_markersize(7)
    _save(fig, path)


#: opacity of the map under the trajectory (the class legend's swatches use it too)
MAP_ALPHA = 0.55


def _class_handles(labels: np.ndarray, classes, pal: np.ndarray) -> list:
    """Legend patches of the map's classes that the figure shows, with their colours (unknown when present)."""
    from matplotlib.patches import Patch

    counts = np.bincount(labels.ravel(), minlength=256)
    shown = [(name, pal[i]) for i, name in enumerate(classes) if counts[i]]
    if counts[IGNORE]:
        shown.append(("unknown", pal[IGNORE]))
    return [Patch(facecolor=tuple(c / 255.0), alpha=MAP_ALPHA, edgecolor="0.4", lw=0.5, label=name)
            for name, c in shown]


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in ``mask``."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def plot_errors(path, est: Trajectory, gt: Trajectory, title: str = "SWA-PF errors over time") -> None:
    """Position, yaw and altitude error over time, with the filter's own std_xy and convergence.

    Frames not converged are shaded (each frame's span reaching halfway to its neighbours); the first
    converged frame is marked; the yaw and altitude axes are scaled to the converged frames (the errors
    before convergence, often half a turn, are on the position panel's log scale)."""
    from matplotlib.figure import Figure  # not pyplot: a notebook's backend and figures are left alone

    from localize.metrics import align

    ie, ig = align(est, gt)
    t = est.t[ie] if est.t is not None else est.frame[ie]
    pos = np.hypot(est.x[ie] - gt.x[ig], est.y[ie] - gt.y[ig])
    yaw = np.degrees(wrap_angle(est.yaw[ie] - gt.yaw[ig]))
    alt = est.alt[ie] - gt.alt[ig]
    conv = est.converged[ie] if est.converged is not None else np.ones(ie.size, bool)
    # the first convergence is the filter's own over all its frames, as the metrics count it (ground truth may
    # start later, or the confirmation lapse before it starts)
    conv_all = est.converged if est.converged is not None else np.ones(len(est.frame), bool)
    t_all = est.t if est.t is not None else est.frame
    mk = {"marker": "o", "ms": 3} if ie.size < 2 else {}  # one frame: a marker, as a line of one point is not drawn
    fig = Figure(figsize=(10, 8))
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].semilogy(t, np.maximum(pos, 1e-2), color="tab:red", label="position error", **mk)
    if est.std_xy is not None:
        axes[0].semilogy(t, 2.45 * est.std_xy[ie], color="tab:gray", ls="--", label="95 % radius (filter)", **mk)
    axes[0].axhline(10, color="k", lw=0.6, ls=":", label="10 m (Recall@10m)")
    axes[0].set_ylabel("position error (m)")
    axes[1].plot(t, yaw, color="tab:green", **mk)
    axes[1].set_ylabel("yaw error (deg)")
    axes[2].plot(t, alt, color="tab:purple", **mk)
    axes[2].set_ylabel("altitude error (m)")
    axes[2].set_xlabel("t (s)" if est.t is not None else "frame")
    half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.5
    # one collection of shaded spans per panel (an axvspan per stretch took a minute at 30,000 frames that
    # converge and lapse in turn); x in data, y over the whole panel
    xr = [(t[a] - half, t[b] - t[a] + 2 * half) for a, b in _spans(~conv)]
    if xr:
        for ax in axes:
            ax.broken_barh(xr, (0, 1), transform=ax.get_xaxis_transform(), facecolor="0.9", zorder=0,
                           label="not converged" if ax is axes[0] else None)
    first = float(t_all[int(np.argmax(conv_all))]) if conv_all.any() else None
    if first is not None and first <= float(t[-1]):  # after the truth ends: off this plot, not drawn
        first = max(first, float(t[0]))  # before the truth starts: at its edge
        for ax in axes:
            ax.axvline(first, color=ESTIMATE_COLOR, lw=0.9, ls="--", label="first convergence" if ax is axes[0] else None)
    if conv.any():
        for ax, v, floor in ((axes[1], yaw, 5.0), (axes[2], alt, 5.0)):
            lim = max(floor, 1.5 * float(np.nanmax(np.abs(v[conv]))))
            if np.nanmax(np.abs(v)) > lim:  # larger errors before convergence run off this scale
                ax.set_ylim(-lim, lim)
                ax.text(0.005, 0.96, "scaled to the converged frames", transform=ax.transAxes, fontsize=7,
                        va="top", color="0.35")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title(title)
    _save(fig, path)
