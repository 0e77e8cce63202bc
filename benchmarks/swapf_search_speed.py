"""Track search speed: one scored frame (all cells x headings) on the Dubai tile 8 map.

Prints, from the same run and on the same frames: ``TrackSearch.add`` (the per-class cost planes'
DFTs computed once per map, one kernel DFT per class present and one inverse per heading), against a
reference that correlates each plane with OpenCV's ``filter2D`` per class and heading (the first
version: it transforms the plane again on every call), the largest difference between the two scores,
and for scale the sensor model's weighting of N = 5,000 particles on the same frames.

    .venv/bin/python benchmarks/swapf_search_speed.py [--frames 6]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402


def filter2d_frame(s, obs, alt: float, j: int) -> np.ndarray:
    """The reference: heading ``j``'s frame score by one ``cv2.filter2D`` correlation per class."""
    import cv2

    kr, kc = s.sample_cells(obs, alt, j)  # the same sample cells as TrackSearch's
    r0, c0 = int(kr.min()), int(kc.min())
    kh, kw = int(kr.max()) - r0 + 1, int(kc.max()) - c0 + 1
    cost = np.zeros((s.hg, s.wg), np.float32)
    ker = np.zeros((kh, kw), np.float32)
    pt, pl = max(0, -r0), max(0, -c0)
    pb, pr = max(0, r0 + kh - 1), max(0, c0 + kw - 1)
    for c in np.unique(obs.cls):
        m = obs.cls == c
        ker[:] = 0
        np.add.at(ker, (kr[m] - r0, kc[m] - c0), obs.w[m])
        src = cv2.copyMakeBorder(s.planes[int(c)], pt, pb, pl, pr, cv2.BORDER_CONSTANT, value=s.oom)
        out = cv2.filter2D(src, -1, ker, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        cost += out[r0 + pt : r0 + pt + s.hg, c0 + pl : c0 + pl + s.wg]
    return -s.temperature * cost


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=6, help="frames timed (default 6)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "swapf_search_speed.md")
    a = ap.parse_args()
    import swapf_accuracy as acc

    from localize.formats import atomic_write_text
    from localize.swapf.localizer import Localizer

    wmap, _ = acc.load_dubai_tile8()
    gt, tel, labels, loc_map, cfg, _ = acc.scene_inputs(acc.SCENES["fixed200"], wmap, None, None, 0, a.frames,
                                                        ["search.enabled=true"])
    t0 = time.perf_counter()
    loc = Localizer(loc_map, acc.CAM, cfg, np.random.default_rng(0), has_alt=True)
    fit = time.perf_counter() - t0
    s = loc.search
    s.start()
    s.dx[:] = np.linspace(-60, 60, s.dx.size)  # tracks part-way through a window, as in a flight
    s.dy[:] = np.linspace(40, -40, s.dy.size)
    obs = [loc.observe(lab) for lab in labels]
    t0 = time.perf_counter()
    s.add(obs[0], 200.0)  # the first scored frame computes the planes' DFTs: once per map (reported with the fit)
    first = time.perf_counter() - t0
    dft, ref, diff = [], [], 0.0
    for o in obs:  # interleaved, so that load changes hit both alike
        s.age = 0
        s.acc[:] = 0.0  # one frame's scores (their spread is under search.evidence_cap_nats: no clipping)
        t = time.perf_counter()
        s.add(o, 200.0)
        dft.append(time.perf_counter() - t)
        got = s.acc.copy()
        t = time.perf_counter()
        want = np.stack([filter2d_frame(s, o, 200.0, j) for j in range(s.cfg.yaw_bins)])
        ref.append(time.perf_counter() - t)
        diff = max(diff, float(np.abs(got - want).max() / max(1.0, np.abs(want).max())))
    states = loc.sample_poses(5000, np.random.default_rng(1), None)
    states[:, 2] = 200.0
    step = []
    for o in obs:
        t = time.perf_counter()
        loc.sensor.log_likelihood(states, o)
        step.append(time.perf_counter() - t)
    med_dft, med_ref = statistics.median(dft), statistics.median(ref)
    lines = ["# Track search speed: one scored frame on the Dubai tile 8 map", "",
             f"Command: `.venv/bin/python benchmarks/swapf_search_speed.py --frames {a.frames}`", "",
             f"{describe()}. Map {wmap.shape[1]} x {wmap.shape[0]} px at {wmap.meters_per_pixel:g} m/px: "
             f"{s.hg} x {s.wg} cells of {s.cell_m:g} m x {s.cfg.yaw_bins} headings; frames of the fixed200 "
             f"flight without building heights or vehicles (512 x 512 px, 200 m, K = {obs[0].u.size} samples). Median of {a.frames} frames, "
             "each timed both ways in turn.", "",
             "| | one scored frame (s) | ratio |", "|---|---|---|",
             f"| filter2D per class and heading (reference) | {med_ref:.3f} | 1.00x |",
             f"| DFT, plane transforms once per map (`TrackSearch.add`) | {med_dft:.3f} | {med_ref / med_dft:.2f}x |", "",
             f"Largest difference between the two frame scores, relative to the largest score: {diff:.1e}.",
             f"Search fit (cost planes) with the localizer's map fit: {fit:.2f} s; the first scored frame, which also "
             f"computes the planes' DFTs (once per map): {first:.2f} s."]
    lines.append(f"For scale, the sensor model's log-likelihood of {len(states)} particles on the same frames: "
                 f"{statistics.median(step) * 1e3:.1f} ms (median).")
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
