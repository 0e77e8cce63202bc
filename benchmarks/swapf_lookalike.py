"""Diagnosis of the accuracy benchmark's slow runs: could the truth have been told apart in time?

For every run of ``swapf_accuracy``'s fixed200 scene (window: frames 0-10, the target's "converged within
10 frames") and kidnap scene (window: the 20 frames after the jump), the same flight is localized as in
that benchmark, then the window's frames are scored under the filter's own likelihood (broad sigma, as
while the cloud is spread) along two paths that share the true relative motion:

- the truth's path, and
- the path of the filter's estimate at the window's end, carried back rigidly (the pose the filter held).

Both are refined by a local search (+-8 m, +-4 deg). A negative margin (truth - estimate, summed nats
over the window) means the likelihood itself preferred the wrong pose on those frames: no search and no
convergence rule could have declared the truth in time. A positive margin means the filter missed a
better hypothesis (a search or recovery limit). Also listed: the map class whose samples cost the truth
most (its weight share and mean cost, in units of the floor), which names what misled the likelihood, and
for every run what the terrain offers in its window (:func:`window_cues`, on the noise-free frames at
the true poses): the share of the view within 2 px of a class boundary, and the share off the map. A
flight over a lake or bare land sees few boundaries; the summary lines say whether the slow runs are the
ones with the fewest.

    .venv/bin/python benchmarks/swapf_lookalike.py [--seeds 20] [--scenes fixed200,kidnap]

Writes ``benchmarks/results/swapf_lookalike.md``. Not a timing benchmark.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

from swapf_accuracy import CAM, SCENES, scene_inputs  # noqa: E402

from localize.formats import atomic_write_text  # noqa: E402
from localize.swapf.localizer import Localizer, localize_flight  # noqa: E402
from pipelines.synth import building_heights, load_dubai_tile8, place_vehicles, render_flight  # noqa: E402

SHIFTS_M = np.arange(-8.0, 8.1, 2.0)
YAWS = np.deg2rad([-4.0, -2.0, 0.0, 2.0, 4.0])


def carried_path(anchor: np.ndarray, truth: np.ndarray, end: int) -> np.ndarray:
    """The truth's path (T, 4) moved rigidly so that its pose at ``end`` becomes ``anchor``."""
    th = anchor[3] - truth[end, 3]
    c, s = np.cos(th), np.sin(th)
    d = truth[:, :2] - truth[end, :2]
    return np.column_stack([anchor[0] + c * d[:, 0] - s * d[:, 1], anchor[1] + s * d[:, 0] + c * d[:, 1],
                            truth[:, 2], truth[:, 3] + th])


def best_nearby(sensor, observations, path: np.ndarray) -> float:
    """Highest summed log-likelihood over rigid perturbations of ``path`` (all frames, one call each)."""
    dx, dy, dyaw = (a.ravel() for a in np.meshgrid(SHIFTS_M, SHIFTS_M, YAWS, indexing="ij"))
    total = np.zeros(dx.size)
    end = path[-1]
    for p, obs in zip(path, observations):
        # rotate the perturbation about the window's end pose, as carried_path does
        rel = p[:2] - end[:2]
        c, s = np.cos(dyaw), np.sin(dyaw)
        states = np.column_stack([end[0] + dx + c * rel[0] - s * rel[1], end[1] + dy + s * rel[0] + c * rel[1],
                                  np.full(dx.size, p[2]), p[3] + dyaw])
        total += sensor.log_likelihood(states, obs)
    return float(total.max())


def costliest_class(sensor, observations, path: np.ndarray, classes) -> str:
    """Map class with the largest weighted cost along ``path``: 'name (share w, mean cost / floor)'."""
    share, cost = {}, {}
    for p, obs in zip(path, observations):
        for k in np.unique(obs.cls):
            m = obs.cls == k
            sub = dataclasses.replace(obs, cls=obs.cls[m], u=obs.u[m], v=obs.v[m], w=obs.w[m] / obs.w[m].sum())
            share.setdefault(k, []).append(float(obs.w[m].sum()))
            cost.setdefault(k, []).append(float(sensor.cost(p[None], sub)[0]))
    n = len(observations)
    score = {k: sum(a * b for a, b in zip(share[k], cost[k])) / n for k in share}
    k = max(score, key=score.get)
    return f"{classes[k]} ({np.sum(share[k]) / n:.2f}, {np.mean(cost[k]) / sensor.cfg.floor:.2f})"


def window_cues(wmap, heights, vehicles, gt, w0: int, w1: int) -> tuple[float, float]:
    """(boundary share, off-map share) of the window's noise-free label frames at the true poses, mean
    over frames. Boundary share: pixels on the map within 2 px (5 x 5 box) of another class (buildings,
    roads, vehicles, shores...), over the pixels on the map: what a semantic likelihood can lock on to."""
    import cv2

    sub = type(gt)(*(np.asarray(a)[w0:w1 + 1] for a in (gt.frame, gt.x, gt.y, gt.alt, gt.yaw)))
    frames = render_flight(wmap, CAM, sub, heights=heights, vehicles=vehicles, noise="none", rng=np.random.default_rng(0))
    box = np.ones((5, 5), np.uint8)
    bnd, off = [], []
    for lab in frames:
        valid = lab != 255
        near_other = np.zeros(lab.shape, bool)
        for c in np.unique(lab[valid]):
            m = lab == c
            near_other |= cv2.dilate(m.astype(np.uint8), box).astype(bool) & ~m
        bnd.append(float((near_other & valid).sum() / max(int(valid.sum()), 1)))
        off.append(float(1.0 - valid.mean()))
    return float(np.mean(bnd)), float(np.mean(off))


def diagnose(scene: str, seed: int, wmap, heights, vehicles, frames: int) -> dict:
    spec = SCENES[scene]
    gt, tel, labels, loc_map, cfg, kidnap_at = scene_inputs(spec, wmap, heights, vehicles, seed, frames)
    res = localize_flight(loc_map, CAM, list(zip(gt.frame.tolist(), labels)), tel, cfg, seed=seed)
    w0, w1 = (kidnap_at, kidnap_at + 20) if kidnap_at is not None else (0, 10)
    tr = res.trajectory
    err = np.hypot(tr.x - gt.x, tr.y - gt.y)
    ok = tr.converged & (err <= 10.0)
    hit = np.nonzero(ok[w0:w1 + 1])[0]
    row = {"scene": scene, "seed": seed, "window": f"{w0}-{w1}", "in_time": bool(hit.size),
           "converged_at": int(w0 + hit[0]) if hit.size else None, "err_end_m": float(err[w1]),
           # a kidnapping is a recovery only for a run that had converged before the jump (as swapf_accuracy)
           "counted": kidnap_at is None or bool(ok[:kidnap_at].any())}
    row["boundary"], row["off_map"] = window_cues(wmap, heights, vehicles, gt, w0, w1)
    if hit.size or not row["counted"]:
        return row
    loc = Localizer(loc_map, CAM, cfg, np.random.default_rng(seed), has_alt=tel.alt is not None)
    loc.sensor.adapt(None)  # the broad likelihood the filter uses while its cloud is spread
    frames_w = list(range(w0, w1 + 1))
    obs = [loc.observe(labels[f]) for f in frames_w]
    keep = [i for i, o in enumerate(obs) if o is not None]
    obs = [obs[i] for i in keep]
    truth_w = np.column_stack([gt.x, gt.y, gt.alt, gt.yaw])[frames_w]
    truth = truth_w[keep]
    est_end = np.array([tr.x[w1], tr.y[w1], tr.alt[w1], tr.yaw[w1]])
    t_ll = best_nearby(loc.sensor, obs, truth)
    row["truth_cost"] = costliest_class(loc.sensor, obs, truth, loc_map.classes)
    if err[w1] > 10.0:
        e_ll = best_nearby(loc.sensor, obs, carried_path(est_end, truth_w, len(truth_w) - 1)[keep])
        row["margin_nats"] = t_ll - e_ll
        row["verdict"] = "likelihood preferred the wrong pose" if t_ll < e_ll else "filter missed the better truth"
    else:
        row["verdict"] = "estimate right, not yet declared converged"
    return row


def cue_summary(runs: list[dict], slow: list[dict]) -> str:
    """Whether the slow runs are those whose windows see the fewest class boundaries."""
    fast = [r for r in runs if r["in_time"]]
    order = sorted(runs, key=lambda r: r["boundary"])
    lowest = order[:len(slow)]
    rng = lambda rs: (f"median {np.median([r['boundary'] for r in rs]):.1%} ({min(r['boundary'] for r in rs):.1%}-"  # noqa: E731
                      f"{max(r['boundary'] for r in rs):.1%})") if rs else "none"
    return (f"boundary share in the window: slow runs {rng(slow)}, runs in time {rng(fast)}; of the {len(slow)} "
            f"runs with the fewest boundaries, {sum(not r['in_time'] for r in lowest)} are slow "
            f"(seeds {[r['seed'] for r in lowest]})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--scenes", default="fixed200,kidnap")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "swapf_lookalike.md"))
    a = ap.parse_args()
    for s in a.scenes.split(","):
        if s not in ("fixed200", "kidnap"):
            ap.error(f"--scenes: {s!r}, expected fixed200 and/or kidnap (the scenes with a time window)")
    # the windows: frames 0-10 (fixed200), and 20 frames after the jump at frames/2 (kidnap)
    least = 42 if "kidnap" in a.scenes.split(",") else 11
    if a.frames < least:
        ap.error(f"--frames: {a.frames}, expected at least {least} for --scenes {a.scenes} (the kidnap's window "
                 "ends 20 frames after its jump at frames/2; fixed200's at frame 10)")
    t0 = time.perf_counter()
    wmap, _ = load_dubai_tile8()
    heights = building_heights(wmap, np.random.default_rng(0))
    vehicles = place_vehicles(wmap, np.random.default_rng(0))
    rows = []
    for scene in a.scenes.split(","):
        for seed in range(a.seeds):
            r = diagnose(scene, seed, wmap, heights, vehicles, a.frames)
            rows.append(r)
            print(f"{scene} seed {seed}: " + ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("scene", "seed")),
                  flush=True)
    lines = ["# SWA-PF look-alike diagnosis of the accuracy benchmark's slow runs", "",
             "command: `.venv/bin/python benchmarks/swapf_lookalike.py" + (" " + " ".join(sys.argv[1:]) if sys.argv[1:] else "") + "`",
             f"machine: {describe()}; load average at the start: {os.getloadavg()[0]:.2f}; total {time.perf_counter() - t0:.0f} s", "",
             "Window: fixed200 frames 0-10, kidnap the 20 frames after the jump. Runs converged (declared and within "
             "10 m) inside their window are counted, not diagnosed; kidnap runs not converged before the jump are "
             "not counted (as in swapf_accuracy). margin = best summed log-likelihood near the true "
             "path minus best near the filter's own pose carried back along the true motion (broad sigma); "
             "truth's costliest class: (mean weight share per frame, mean cost / floor); cues: the window's "
             "noise-free frames at the true poses, share of the view on a class boundary / off the map.", "",
             "| scene | seed | window | error at window end (m) | margin (nats) | verdict | truth's costliest class | cues: boundary / off map |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["in_time"] or not r["counted"]:
            continue
        m = f"{r['margin_nats']:+.1f}" if "margin_nats" in r else "-"
        lines.append(f"| {r['scene']} | {r['seed']} | {r['window']} | {r['err_end_m']:.0f} | {m} | {r['verdict']} | "
                     f"{r['truth_cost']} | {r['boundary']:.1%} / {r['off_map']:.0%} |")
    lines.append("")
    for scene in a.scenes.split(","):
        rs = [r for r in rows if r["scene"] == scene and r["counted"]]
        skipped = [r["seed"] for r in rows if r["scene"] == scene and not r["counted"]]
        slow = [r for r in rs if not r["in_time"]]
        by = {v: sum(r.get("verdict") == v for r in slow) for v in
              ("likelihood preferred the wrong pose", "filter missed the better truth", "estimate right, not yet declared converged")}
        lines.append(f"- {scene}: {len(rs) - len(slow)} of {len(rs)} runs in time; of the {len(slow)} others: "
                     + "; ".join(f"{v}: {n}" for v, n in by.items())
                     + (f" (not converged before the jump, not counted: seeds {skipped})" if skipped else ""))
        if slow:
            lines.append("  " + cue_summary(rs, slow))
    text = "\n".join(lines) + "\n"
    atomic_write_text(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
