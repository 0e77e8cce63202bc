"""Exhaustive track search: every place and heading of the map, scored along its dead-reckoned track.

While the filter has no confirmed estimate, a particle cloud of a few thousand poses covers a city-sized
map and 360 degrees of heading only thinly, and the true pose can take many frames to be drawn and
kept. The search covers all of them: each hypothesis is a grid cell of the map (``cell_m``) and one of
``yaw_bins`` headings at the anchor frame, carried forward by the telemetry (the motion model without
its noise), and scored on every ``every``-th frame with the sensor's gaussian likelihood at a fixed
``sigma_m``. A frame's score for all cells of one heading is a correlation of the per-class cost planes
(the capped distance maps through the cost curve, averaged over each cell) with the frame's weighted
samples binned to cells, computed with the DFT (the planes' transforms once per map), so the cost does
not grow with the number of hypotheses per cell.

The best track's margin over the best track ending more than ``exclusion_m`` away from it is a
likelihood ratio over all the frames since the anchor: the filter is pointed at the best track when
the margin is clear, and an estimate on it is confirmed by it. The altitude must be measured (an
``alt`` column): the frame's scale on the map comes from it. Tracks drift with the telemetry's
errors, so the search re-anchors every ``window_frames`` frames, keeping the evidence (``regrid``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from localize.camera import odometry_step
from localize.formats import wrap_angle
from localize.schema import ConfigError
from localize.swapf.distance_map import DistanceMap
from localize.swapf.kernels import CostCurve
from localize.swapf.observation import SemanticObservation


@dataclass
class SearchConfig:
    """The exhaustive track search (see :mod:`localize.swapf.search`)."""

    enabled: bool = False  # the exhaustive track search (needs an alt column); see the section's text
    cell_m: float = 6.0  # grid cell of the hypotheses (metres; rounded to whole map pixels)
    yaw_bins: int = 48  # headings per cell (7.5 deg)
    max_memory_gib: float = 4.0  # a map whose grid needs more is an error that says which key to change
    sigma_m: float = 10.0  # the likelihood's distance scale for the search (sensor.floor and temperature as the filter's)
    every: int = 2  # score every this many frames (consecutive frames overlap: little new per frame)
    every_confirmed: int = 6  # while the estimate is confirmed: the true track keeps its lead at a third of the cost
    window_frames: int = 12  # re-anchor (keeping the evidence) every this many frames: the tracks drift
    min_frames: int = 3  # frames scored before the search points the filter anywhere
    margin_nats: float = 10.0  # the best track must beat every track ending > convergence.probe_exclusion_m away by this
    agree_m: float = 15.0  # an estimate this close to the best track is on it (confirmed when the margin is clear)
    #: ... and when the convergence monitor's look-alike evidence is at least this (nats; the monitor
    #: alone confirms at convergence.evidence_min_nats): two tests that agree, the search over the whole
    #: map, the monitor's with the filter's finer likelihood
    confirm_evidence_nats: float = 0.0
    #: no track falls more than this below the best (a uniform prior mixed in on every scored frame): a
    #: track that has led for a long time can then be overtaken when the vehicle is not where it says
    evidence_cap_nats: float = 300.0
    #: the search's best track vetoes the convergence monitor: an estimate is not newly confirmed while
    #: the best track ends farther than convergence.probe_exclusion_m from it, and a confirmed one loses
    #: its confirmation when the best track ends that far away by margin_nats (see localize_flight)
    veto: bool = True
    #: ... and a new confirmation also needs the best track (on the estimate) to lead by this much (nats).
    #: The default, margin_nats' default, leaves confirming to the search alone: on segmented frames the
    #: look-alike tests confirmed wrong places that the search ranked first by only 5-6 nats
    #: (benchmarks/results/pipeline_demo_train_seeds.md); 0 = being the best track is enough
    veto_margin_nats: float = 10.0
    #: on re-anchoring, a track takes its neighbours' evidence (one cell, one heading bin) less this: the
    #: tracks follow the telemetry's drift (null = no neighbours: each track dead-reckons from its anchor)
    drift_nats: Optional[float] = 1.0
    inject_fraction: float = 0.5  # the estimate elsewhere (> convergence.probe_exclusion_m off): this fraction of the
    #   particles redrawn around the best track,
    inject_weight: float = 0.5  # holding this total prior weight
    #: an unconfirmed estimate elsewhere is also shown the best track (inject_fraction, inject_weight)
    #: before its margin is clear, when the estimate's own track (the best ending within agree_m of it)
    #: trails it by this much (nats) and the best track has stayed in one place (within agree_m) for
    #: window_frames / every scored frames, until an estimate is confirmed after the search's (re)start.
    #: The demo flight's cloud sat 500-1000 m off for 50 frames, 2-5 nats a frame worse than the truth,
    #: while the best track stayed on the truth with a margin of 5-10 nats. A best track that has just
    #: moved can be a few bad frames' work; after a confirmation, a cloud that lost it in a stretch of bad
    #: labels is still where the search confirmed it (held-out flight 3: 80 nats towards a place 670 m
    #: off). null = off (only a clear margin points the filter)
    lead_nats: Optional[float] = 20.0
    #: while the search is on, the convergence monitor's reseeding (convergence.reseed_fraction) is
    #: off: its candidates are picked by the frame that then weighs them, so a look-alike gets a head start
    #: and can take over a cloud the search has on the true track (swapf_accuracy_search.md, notes)
    replaces_reseed: bool = True

    def validate(self) -> None:
        if self.cell_m <= 0 or self.sigma_m <= 0 or self.agree_m < 0:
            raise ConfigError(f"search.cell_m / sigma_m / agree_m: got {self.cell_m} / {self.sigma_m} / {self.agree_m}, "
                              "expected > 0 / > 0 / >= 0")
        if self.max_memory_gib <= 0:
            raise ConfigError(f"search.max_memory_gib: got {self.max_memory_gib}, expected > 0")
        if self.drift_nats is not None and self.drift_nats <= 0:
            raise ConfigError(f"search.drift_nats: got {self.drift_nats}, expected > 0 or null")
        if not 4 <= self.yaw_bins <= 720:
            raise ConfigError(f"search.yaw_bins: got {self.yaw_bins}, expected 4..720")
        if self.every < 1 or self.every_confirmed < 1 or self.min_frames < 1:
            raise ConfigError(f"search.every / every_confirmed / min_frames: got {self.every} / "
                              f"{self.every_confirmed} / {self.min_frames}, expected >= 1")
        if self.window_frames < self.every * self.min_frames:
            raise ConfigError(f"search.window_frames: got {self.window_frames}, expected >= every x min_frames "
                              f"({self.every * self.min_frames}): a window must score min_frames frames")
        if self.confirm_evidence_nats < 0:
            raise ConfigError(f"search.confirm_evidence_nats: got {self.confirm_evidence_nats}, expected >= 0")
        if self.veto_margin_nats < 0:
            raise ConfigError(f"search.veto_margin_nats: got {self.veto_margin_nats}, expected >= 0")
        if not 0 <= self.margin_nats < self.evidence_cap_nats:
            raise ConfigError(f"search.margin_nats / evidence_cap_nats: got {self.margin_nats} / "
                              f"{self.evidence_cap_nats}, expected 0 <= margin_nats < evidence_cap_nats")
        if self.lead_nats is not None and not self.lead_nats > 0:
            raise ConfigError(f"search.lead_nats: got {self.lead_nats}, expected > 0 or null (off)")
        if not 0 < self.inject_fraction < 1 or not 0 < self.inject_weight < 1:
            raise ConfigError(f"search.inject_fraction / inject_weight: got {self.inject_fraction} / "
                              f"{self.inject_weight}, expected (0, 1)")


class TrackSearch:
    """The accumulated log-likelihood of every (cell, heading) hypothesis since the anchor frame."""

    def __init__(self, dmap: DistanceMap, gsd_per_alt: float, floor: float, oom: "float | None", temperature: float,
                 cfg: SearchConfig):
        """``oom``: a sample's cost off the map; None = the most one on the map can cost (:meth:`CostCurve.gaussian`)."""
        cfg.validate()
        self.cfg = cfg
        mpp = dmap.meters_per_pixel
        self.g = g = max(1, int(round(cfg.cell_m / mpp)))
        self.cell_m = g * mpp
        self.mpp = mpp
        self.gsd_per_alt = gsd_per_alt
        self.temperature = temperature
        h, w = dmap.shape
        p = dmap.pad
        self.hg, self.wg = h // g, w // g
        if self.hg < 1 or self.wg < 1:
            raise ValueError(f"search.cell_m: {cfg.cell_m} m is larger than the map ({w * mpp:g} x {h * mpp:g} m)")
        # the peak while it runs: the evidence and, on re-anchoring, its neighbours' maximum with the shifted
        # copies it is built from, about five float32 arrays of every hypothesis (measured: 5.0x the
        # evidence in regrid, 4x while the start prior is built)
        gib = 5 * 4 * cfg.yaw_bins * self.hg * self.wg / 2**30
        if gib > cfg.max_memory_gib:
            raise ValueError(f"search: {self.hg} x {self.wg} cells x {cfg.yaw_bins} headings need "
                             f"{f'{gib:.3g}' if gib < 10 else f'{gib:.0f}'} GiB, more "
                             f"than search.max_memory_gib ({cfg.max_memory_gib:g}); raise search.cell_m (memory falls "
                             "with its square) or lower search.yaw_bins")
        curve = CostCurve.gaussian(mpp**2 / (2 * cfg.sigma_m**2), floor, dmap.cap, oom)
        self.oom = float(curve.oom)
        # per class: the cost of a sample anywhere in a cell, averaged over the cell's pixels
        self.planes = [
            np.ascontiguousarray(curve(dmap.dist[c, p : p + self.hg * g, p : p + self.wg * g])
                                 .reshape(self.hg, g, self.wg, g).mean(axis=(1, 3), dtype=np.float64).astype(np.float32))
            for c in range(dmap.dist.shape[0])
        ]
        self._spec: Optional[tuple[int, list]] = None  # (padding in cells, per-class plane DFTs)
        self.yaw0 = np.arange(cfg.yaw_bins) * (2 * np.pi / cfg.yaw_bins)
        self.acc: Optional[np.ndarray] = None  # (yaw_bins, hg, wg) summed log-likelihood, None = inactive
        self.frames = 0  # frames scored since the anchor
        self.age = 0  # frames since the anchor (or the last re-anchoring)
        self.alt = float("nan")
        #: the best track of the last scored frame: (heading bin, anchor row, anchor column, its margin then)
        self.kept: Optional[tuple[int, int, int, float]] = None
        self.streak = 0  # scored frames in a row with the best track in the same place (keep_best)
        self.confirmed = False  # an estimate was confirmed since the search (re)started (the localizer sets it)
        self.after_relocalization = False  # (re)started by a re-localization (the localizer sets it)

    @property
    def active(self) -> bool:
        return self.acc is not None

    def start(self, log_prior: Optional[np.ndarray] = None) -> None:
        """Anchor the hypotheses at the current frame; ``log_prior`` (yaw_bins, hg, wg): each one's prior
        log-probability (up to a constant: e.g. the localizer's start prior), else uniform."""
        n = self.cfg.yaw_bins
        if log_prior is not None and log_prior.shape != (n, self.hg, self.wg):
            raise ValueError(f"TrackSearch.start: log_prior of shape {log_prior.shape}, expected {(n, self.hg, self.wg)}")
        self.acc = np.zeros((n, self.hg, self.wg), np.float32) if log_prior is None else log_prior.astype(np.float32)
        self.dx = np.zeros(n)  # each track's displacement since the anchor (metres)
        self.dy = np.zeros(n)
        self.yaw = self.yaw0.copy()  # each track's heading now
        self.frames = self.age = 0
        self.kept = None
        self.streak = 0
        self.confirmed = False

    def stop(self) -> None:
        self.acc = None
        self.kept = None
        self.streak = 0
        self.confirmed = False

    @property
    def last_best(self) -> Optional[tuple[np.ndarray, float]]:
        """(pose, margin): the track that was best on the last scored frame, where it is now (carried by
        the telemetry since, like every track), and its margin on that frame; None before a frame is scored.

        Between scored frames the vehicle moves on (up to ``every_confirmed`` frames): the pose of the
        scoring frame would lag the estimate by that much flight."""
        if self.kept is None:
            return None
        j, r, q, margin = self.kept
        return self.pose_of(j, r, q), margin

    def keep_best(self, exclusion_m: float) -> tuple[np.ndarray, float]:
        """Find the best track and its margin (:meth:`best`) and keep it (``last_best``); ``streak``
        counts the scored frames in a row whose best track ends within ``agree_m`` of the last one's."""
        prev = self.last_best
        j, r, q = (int(v) for v in np.unravel_index(int(np.argmax(self.acc)), self.acc.shape))
        pose, margin = self.best(exclusion_m)
        self.kept = (j, r, q, margin)
        same = prev is not None and math.hypot(*(pose[:2] - prev[0][:2])) <= self.cfg.agree_m
        self.streak = self.streak + 1 if same else 1
        return pose, margin

    def regrid(self) -> None:
        """Re-anchor at the current frame, keeping the evidence: each heading's plane is shifted by its
        track's displacement in whole cells, the sub-cell rest staying in the track. The anchor cells
        are then where the tracks are now, so the block cost planes stay aligned with them however long
        the search runs. The telemetry's errors make the true track drift from every dead-reckoned one,
        so each track then also takes the evidence of its neighbours (one cell, one heading bin) less
        ``search.drift_nats``: a max-product step of a motion model whose noise is a cell and a bin per
        window."""
        acc = self.acc
        for j in range(acc.shape[0]):
            sr, sq = int(round(self.dy[j] / self.cell_m)), int(round(self.dx[j] / self.cell_m))
            plane = acc[j]
            low = float(plane.min())
            out = np.full_like(plane, low)  # cells with no history: never ahead of one with some
            if abs(sr) < self.hg and abs(sq) < self.wg:
                out[max(0, sr) : self.hg + min(0, sr), max(0, sq) : self.wg + min(0, sq)] = \
                    plane[max(0, -sr) : self.hg + min(0, -sr), max(0, -sq) : self.wg + min(0, -sq)]
            acc[j] = out
            self.dx[j] -= sq * self.cell_m
            self.dy[j] -= sr * self.cell_m
            if self.kept is not None and self.kept[0] == j:  # the kept track's anchor moves with its plane
                self.kept = (j, self.kept[1] + sr, self.kept[2] + sq, self.kept[3])
        if self.cfg.drift_nats is not None:
            kernel = np.ones((3, 3), np.uint8)
            near = np.stack([cv2.dilate(plane, kernel, borderType=cv2.BORDER_REPLICATE) for plane in acc])
            near = np.maximum(near, np.maximum(np.roll(near, 1, axis=0), np.roll(near, -1, axis=0)))
            np.maximum(acc, near - np.float32(self.cfg.drift_nats), out=acc)
        self.age = 0

    def move(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        """Carry every track over one telemetry step (:func:`localize.camera.odometry_step`)."""
        if self.acc is None:
            return
        self.dx, self.dy, self.yaw = odometry_step(self.dx, self.dy, self.yaw, vx, vy, yaw_rate, dt)
        self.age += 1

    def _spectra(self, reach: int) -> tuple[int, list]:
        """The per-class cost planes' DFTs, padded by at least ``reach`` cells of off-map cost on each
        side (computed again, with room to spare, when a frame reaches farther)."""
        if self._spec is None or self._spec[0] < reach:
            pad = int(math.ceil(1.25 * reach)) + 1
            h, w = self.hg + 2 * pad, self.wg + 2 * pad
            size = (cv2.getOptimalDFTSize(h), cv2.getOptimalDFTSize(w))
            specs = []
            for plane in self.planes:
                src = np.zeros(size, np.float32)  # beyond h x w: never read by a valid output cell
                src[:h, :w] = self.oom
                src[pad : pad + self.hg, pad : pad + self.wg] = plane
                specs.append(cv2.dft(src))
            self._spec = (pad, specs)
        return self._spec

    def sample_cells(self, obs: SemanticObservation, alt: float, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols): each sample's cell relative to the anchor cell of a track of heading bin ``j``."""
        s = alt * self.gsd_per_alt / self.mpp  # map pixels per UAV pixel
        yaw = float(self.yaw[j])
        a, b = s * math.cos(yaw), s * math.sin(yaw)
        u, v = obs.u.astype(np.float64), obs.v.astype(np.float64)
        # the camera model of kernels.pose_terms, in cells
        kc = np.floor(0.5 + (a * u + b * v + self.dx[j] / self.mpp) / self.g).astype(np.int64)
        kr = np.floor(0.5 + (b * u - a * v + self.dy[j] / self.mpp) / self.g).astype(np.int64)
        return kr, kc

    def frame_log_likelihood(self, obs: SemanticObservation, alt: float, j: int,
                             groups: Optional[list] = None) -> np.ndarray:
        """(hg, wg) log-likelihood of this frame for every track of heading bin ``j`` (at its current pose).

        Per class, a correlation of the cost plane with the frame's sample weights binned to cells
        (relative to the anchor cell), summed over the classes in the frequency domain: the planes'
        DFTs are computed once, so a heading costs one DFT per class present and one inverse.
        ``groups``: the frame's (class, sample mask) pairs, when the caller scores many headings."""
        kr, kc = self.sample_cells(obs, alt, j)
        pad, specs = self._spectra(int(max(np.abs(kr).max(), np.abs(kc).max())))
        ker = np.zeros(specs[0].shape, np.float32)
        total = None
        for c, m in groups if groups is not None else _class_groups(obs):
            ker[:] = 0
            np.add.at(ker, (kr[m] + pad, kc[m] + pad), obs.w[m])
            # cost[r, q] = sum_ij ker[i, j] src[r + i, q + j]: plane[r + kr, q + kc], off the map at the oom cost
            prod = cv2.mulSpectrums(specs[c], cv2.dft(ker), 0, conjB=True)
            total = prod if total is None else total + prod
        cost = cv2.idft(total, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)[: self.hg, : self.wg]
        return -self.temperature * cost

    def add(self, obs: Optional[SemanticObservation], alt: float, every: Optional[int] = None) -> bool:
        """Score this frame when it is due (every ``every`` frames since the anchor, by default the
        config's). Returns whether it was."""
        if self.acc is None or obs is None or self.age % (every or self.cfg.every):
            return False
        groups = _class_groups(obs)
        for j in range(self.cfg.yaw_bins):
            self.acc[j] += self.frame_log_likelihood(obs, alt, j, groups)
        np.maximum(self.acc, float(self.acc.max()) - self.cfg.evidence_cap_nats, out=self.acc)
        self.frames += 1
        self.alt = alt
        return True

    def pose_of(self, j: int, r: int, q: int) -> np.ndarray:
        """The current pose (x, y, alt, yaw) of the track anchored at cell (r, q) with heading bin j."""
        return np.array([(q + 0.5) * self.cell_m + self.dx[j], (r + 0.5) * self.cell_m + self.dy[j], self.alt,
                         float(wrap_angle(self.yaw[j]))])

    def _ending_near(self, k: int, xy, radius_m: float) -> Optional[tuple[slice, slice, np.ndarray]]:
        """The anchor cells of heading ``k`` whose track now ends within ``radius_m`` of ``xy``: (rows,
        columns, mask over that window), or None when the window holds no cell."""
        rad = radius_m / self.cell_m
        cr = (xy[1] - self.dy[k]) / self.cell_m - 0.5
        cq = (xy[0] - self.dx[k]) / self.cell_m - 0.5
        r_lo, r_hi = max(0, int(math.floor(cr - rad))), min(self.hg, int(math.ceil(cr + rad)) + 1)
        q_lo, q_hi = max(0, int(math.floor(cq - rad))), min(self.wg, int(math.ceil(cq + rad)) + 1)
        if r_lo >= r_hi or q_lo >= q_hi:
            return None
        near = np.hypot(np.arange(r_lo, r_hi)[:, None] - cr, np.arange(q_lo, q_hi)[None, :] - cq) <= rad
        return slice(r_lo, r_hi), slice(q_lo, q_hi), near

    def best_near(self, xy: np.ndarray, radius_m: float) -> float:
        """The evidence of the best track (any heading) whose current position lies within ``radius_m``
        of ``xy`` (map metres); -inf when none does."""
        out = -np.inf
        for k in range(self.acc.shape[0]):
            w = self._ending_near(k, xy, radius_m)
            if w is not None and w[2].any():
                out = max(out, float(self.acc[k, w[0], w[1]][w[2]].max()))
        return out

    def lead_over(self, xy: np.ndarray, radius_m: float) -> float:
        """How far (nats) the best track leads the best one ending within ``radius_m`` of ``xy``
        (inf when no track ends there: off the map)."""
        return float(self.acc.max()) - self.best_near(xy, radius_m)

    def best(self, exclusion_m: float) -> tuple[np.ndarray, float]:
        """(pose (4,), margin nats): the best track's current pose and its margin over the best track
        whose current position is more than ``exclusion_m`` from it (inf when there is none)."""
        acc = self.acc
        j, r, q = np.unravel_index(int(np.argmax(acc)), acc.shape)
        pose = self.pose_of(j, r, q)
        top = float(acc[j, r, q])
        rival = -np.inf
        for k in range(acc.shape[0]):
            plane = acc[k]
            w = self._ending_near(k, pose, exclusion_m)  # heading k's tracks ending near the best pose
            if w is None:
                rival = max(rival, float(plane.max()))
                continue
            rs, qs, near = w
            win = plane[rs, qs].copy()
            plane[rs, qs] = np.where(near, -np.inf, win)
            rival = max(rival, float(plane.max()))
            plane[rs, qs] = win
        return pose, top - rival


def _class_groups(obs: SemanticObservation) -> list[tuple[int, np.ndarray]]:
    """(class, sample mask) for each class present in the frame's samples."""
    return [(int(c), obs.cls == c) for c in np.unique(obs.cls)]
