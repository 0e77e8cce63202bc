"""Honest convergence for SWA-PF: a look-alike likelihood-ratio test with hysteresis, and lost detection.

The filter's own cluster test (compact and heavy) is necessary but not sufficient: over open land
resampling alone can squeeze the cloud into one confident, arbitrary cluster. So the estimate must
also beat look-alike poses elsewhere on the map (``Localizer.probe_margin``); see
:class:`localize.swapf.config.ConvergenceConfig` for the parameters.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from localize.camera import integrate_odometry
from localize.estimate import Estimate
from localize.swapf.config import ConvergenceConfig


class ConvergenceMonitor:
    """Per frame: ``update(estimate, obs) -> (converged, inject fraction for the next step or None)``."""

    def __init__(self, loc, cfg: ConvergenceConfig, rng, track_search: bool = False):
        self.loc, self.cfg, self.rng = loc, cfg, rng
        #: the multi-frame test's lost side (``window_lost_nats``); off while the exhaustive track search runs:
        #: it is the map-wide test there, and a re-localization restarts it (benchmarks/results/swapf_accuracy_search.md)
        self.window_lost_nats = 0.0 if track_search else cfg.window_lost_nats
        self.evidence = 0.0  # EMA of the look-alike margin (nats)
        self.confident = False
        self.fit_ref: Optional[float] = None  # the estimate's log-likelihood level while confident
        self._since_probe = 0
        self.explored = 0  # particles redrawn around the estimate on the last update (diagnostics)
        self.relocalized = False  # the last update re-localized (the particles changed)
        self.relocalized_fresh = 0  # ... and kept this many fresh candidates (diagnostics)
        #: (obs, estimate mean) of the converged frames since the cloud converged: the multi-frame tests' frames
        self._hist: deque = deque(maxlen=max(1, cfg.window_frames, cfg.hold_frames))
        #: the estimate of the newest kept frame, dead-reckoned to the current frame (``move``)
        self._head: Optional[np.ndarray] = None
        self.window_margin: Optional[float] = None  # the last multi-frame margin (diagnostics)
        self.jumped = False  # the last update found the estimate on another track (the search's veto reads it)
        self.held = False  # the confirmation is kept through negative evidence by the track test (``hold_frames``)
        self._hold_fits: deque = deque(maxlen=3)  # the labels' fit on the held stretch's last tested frames

    def move(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        """Carry the newest kept estimate over one telemetry step (noise-free, the kinematics of
        ``integrate_odometry``), so that the jump test compares like with like however far the
        vehicle flies between kept frames (fast flights, thinned frames, frames without labels)."""
        if self._head is not None:
            h = self._head
            xs, ys, ws = integrate_odometry(h[0], h[1], h[3], [vx], [vy], [yaw_rate], [dt])
            h[0], h[1], h[3] = xs[1], ys[1], ws[1]

    def _forget(self) -> None:
        """Start over: the evidence, the confirmation, the kept frames and rivals are no longer this
        estimate's. (The fit level is kept: the cloud spreading for a frame or two does not make it
        another hypothesis's; a jump and a re-localization clear it too.)"""
        self.evidence, self._since_probe, self.confident, self.held = 0.0, 0, False, False
        self._hold_fits.clear()
        self._hist.clear()
        self._head = None
        self.loc.reset_rivals()

    def update(self, e: Estimate, obs) -> tuple[bool, Optional[float]]:
        cc = self.cfg
        if not cc.enabled:
            return e.converged, None
        inject = None
        self.explored = self.relocalized_fresh = 0
        self.relocalized = relocalized = False
        trusted = self.fit_ref is not None  # the estimate was confirmed and fits at its level
        self.window_margin = None
        tested = hold_ok = False  # the hold test (``hold_frames``) ran on this frame; it passed
        self.jumped = self._head is not None and np.hypot(*(e.mean[:2] - self._head[:2])) > cc.probe_exclusion_m
        if self.jumped:
            # another cluster won: the kept frames, the confirmation, the fit level and the support
            # (positive evidence) were the old track's, not this estimate's. Negative evidence stays,
            # as caution: look-alikes beat the estimate lately, and a jump says nothing for the new
            # place (reset to 0 instead, the track search then confirmed a wrong place on open land
            # after two probes: swapf_accuracy_search.md, thirtieth session)
            evidence = self.evidence
            self._forget()
            self.evidence = min(evidence, 0.0)
            self.fit_ref, trusted = None, False
        if e.converged and obs is not None:
            self._hist.append((obs, e.mean.copy()))
            self._head = e.mean.copy()
        if not e.converged:
            self._forget()
            inject = cc.reseed_fraction  # sensor resetting while the cloud is spread
        elif (self.evidence >= 3 * cc.evidence_min_nats and self._since_probe + 1 < cc.probe_every
              and not self._fit_dropped(e, obs)):
            self._since_probe += 1  # well established and still fitting: re-check every probe_every frames
        elif obs is not None:
            margin, fit = self.loc.probe_margin(e, obs, self.rng)
            self.evidence = cc.evidence_decay * self.evidence + (1 - cc.evidence_decay) * min(margin, 100.0)
            self._since_probe = 0
            fit_dropped = self.fit_ref is not None and fit < self.fit_ref - cc.lost_fit_drop_nats
            trusted = self.fit_ref is not None and not fit_dropped
            if fit_dropped and cc.reseed_on_fit_drop:
                # sensor resetting, as while spread: after a kidnapping the cloud stays compact on the old
                # place, and the probes alone may not find the new one for many frames (kidnap scene: 60 ->
                # 65 % re-converged within 20 frames; benchmarks/results/swapf_accuracy.md)
                inject = cc.reseed_fraction
            if (self.confident and cc.hold_frames > 0 and self.evidence <= -0.5 * cc.lost_nats
                    and (not fit_dropped or self.held)):
                # look-alikes won the recent frames: does the track over the last hold_frames kept
                # frames still tell them apart, and do the labels still fit here? (read below, where
                # the confirmation would be withdrawn; a held one also where it would re-localize)
                tested = True
                self.window_margin = self._window_margin(e, obs, cc.hold_frames)
                hold_ok = self.window_margin is not None and self.window_margin >= cc.window_min_nats
                if hold_ok:
                    # the median of this and the stretch's last two tested frames: one frame that fits
                    # poorly (strong noise, a changed building) is not a kidnapping, which stays
                    kappa = self.loc.label_fit(e.mean, obs, cc.label_fit_tol_m / self.loc.dmap.meters_per_pixel)
                    self._hold_fits.append(kappa if math.isfinite(kappa) else -1.0)
                    hold_ok = float(np.median(self._hold_fits)) >= cc.label_fit_min
            # lost: a look-alike explains the frames better and the estimate no longer fits. Not on a
            # jump's frame for want of a fit level alone: the level went with the old place, and the
            # evidence so far is mostly the old place's (the next frames' margins decide). Not while a
            # held confirmation still passes its test: a frame whose fit collapses in a stretch of map
            # changes looked like a kidnapping, and the re-localization lost the right place
            if (self.evidence <= -cc.lost_nats and (fit_dropped or (self.fit_ref is None and not self.jumped))
                    and not (self.held and hold_ok)):
                relocalized = self._relocalize(obs)
            elif not self.confident and cc.window_frames > 0 and len(self._hist) >= cc.window_min_frames:
                self.window_margin = self._window_margin(e, obs, cc.window_frames)
                if (self.window_lost_nats > 0 and self.window_margin is not None and not trusted
                        and self.window_margin <= -self.window_lost_nats and self.evidence < 0):
                    # the multi-frame test the other way: a look-alike's track leads this estimate's. The
                    # per-frame evidence falls by a few nats a frame there (after a kidnapping the cloud
                    # settled on a wrong place: 20 frames to reach -lost_nats), the track's sum faster
                    relocalized = self._relocalize(obs)
                    self.window_margin = None
            elif self.confident and not fit_dropped and margin > -cc.lost_nats:
                # the level of a good fit; a kidnapping must not drag it down with it: neither a sudden
                # drop nor the first frames after the jump, where the fit may fall by less than
                # lost_fit_drop_nats while a look-alike already wins by lost_nats or more
                self.fit_ref = fit if self.fit_ref is None else 0.8 * self.fit_ref + 0.2 * fit
        # hysteresis: confirmed by evidence >= evidence_min_nats (or by the multi-frame margin, with
        # at least window_evidence_nats of evidence), kept through ambiguous stretches (the tracked
        # history is evidence too) until the evidence turns clearly negative
        by_window = (self.window_margin is not None and self.window_margin >= cc.window_min_nats
                     and self.evidence >= cc.window_evidence_nats)
        # a confirmed estimate whose own fit holds keeps its confirmation while its track over the last
        # hold_frames kept frames leads every kept look-alike's and its labels fit here (a map error
        # makes a look-alike win a stretch of frames, the frames before it still tell them apart; after
        # a kidnapping the old track leads too, but the labels no longer fit it). Once held, a frame
        # whose own fit collapses ends it only by failing the test; a frame without labels tests
        # nothing and leaves it held.
        hold = self.confident and e.converged and ((trusted or self.held) and hold_ok if tested else self.held)
        if e.converged and (self.evidence >= cc.evidence_min_nats or by_window):
            self.confident, self.held = True, False
        elif self.evidence <= -0.5 * cc.lost_nats:
            self.confident = self.held = hold
        else:
            self.held = False  # the evidence recovered: confirmed on its own again
        if not self.held:
            self._hold_fits.clear()
        if e.converged and not self.confident and not trusted and obs is not None and not relocalized \
                and cc.explore_fraction > 0:
            self.explored = self._explore(e)
        return e.converged and self.confident, inject

    def _relocalize(self, obs) -> bool:
        """Lost: re-localize the cloud (:meth:`Localizer.relocalize`) and start over; returns True."""
        self.relocalized_fresh = int(self.loc.relocalize(obs) or 0)
        self._forget()
        self.fit_ref = None
        self.relocalized = True
        return True

    def confirm(self) -> None:
        """Confirmed from outside: the exhaustive track search's best track is this estimate's
        (:mod:`localize.swapf.search`), a look-alike test over the whole map and all the frames since
        its anchor. Kept, as any confirmation, until the evidence turns clearly negative."""
        self.confident, self.held = True, False

    def withhold(self) -> None:
        """Not confirmed from outside: the exhaustive track search prefers a place elsewhere. The
        estimate is no longer trusted at its fit level either (it may be exploring a wrong place)."""
        self.confident = self.held = False
        self.fit_ref = None

    def _explore(self, e: Estimate) -> int:
        """Redraw ``explore_fraction`` of the particles around an unconfirmed estimate.

        Before the first confirmation (or after the fit collapsed) the cloud often settles a few metres
        off the true pose and then only diffuses towards it; fresh poses around it find the better
        fit in a frame or two. A confirmed estimate that still fits is left alone, even when it lost
        its confirmation in a misleading stretch: there the likelihood is flat or wrong and the extra
        spread would feed on itself (the likelihood broadens with the spread).
        """
        cc = self.cfg
        return self.loc.inject_around(e.mean[None], cc.explore_fraction, cc.explore_xy_m, cc.explore_yaw_deg,
                                      cc.explore_weight)

    def _window_margin(self, e: Estimate, obs, frames: int) -> Optional[float]:
        """Multi-frame margin (nats): the estimate's log-likelihood summed over the last ``frames`` kept
        frames minus the best look-alike's along its own track.

        The per-frame margin is against the best of many probes, each judged on this frame alone, so a
        true pose next to a field of near matches never gets far ahead of it (+2 to +5 nats a frame).
        Here each of the probe's best look-alikes, refined locally on this frame, is carried back
        through the kept frames with the estimate's motion in its own heading and scored on each: a
        chance match of one frame falls behind, a true look-alike keeps up.
        """
        cc = self.cfg
        riv = self.loc.rivals()
        if riv is None or riv.shape[0] == 0:
            return None
        riv = self.loc.refine(riv, obs, cc.window_refine, cc.window_refine_xy_m, cc.window_refine_yaw_deg)
        now = e.mean
        est_sum, riv_sum = 0.0, np.zeros(riv.shape[0])
        for o, m in list(self._hist)[-frames:]:  # this frame included
            ll = self.loc.sensor.log_likelihood(np.vstack([m[None], self.loc.move_like(riv, now, m)]), o)
            est_sum += float(ll[0])
            riv_sum += ll[1:]
        return est_sum - float(riv_sum.max())

    def _fit_dropped(self, e: Estimate, obs) -> bool:
        """The estimate's own fit fell ``lost_fit_drop_nats`` below its level (e.g. a kidnapping): probe
        now rather than at the next scheduled probe."""
        if obs is None or self.fit_ref is None:
            return False
        return self.loc.estimate_fit(e, obs) < self.fit_ref - self.cfg.lost_fit_drop_nats
