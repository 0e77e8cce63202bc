"""The localizer's config: one YAML file, one section per component, validated by type.

``swapf localize`` with no ``--config`` uses these defaults, which handle fixed and variable
altitude flights with or without an ``alt`` column (altitude range 100-600 m) over any map.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Literal, Optional

from localize.estimate import EstimatorConfig
from localize.filter import FilterConfig
from localize.motion import MotionConfig
from localize.schema import ConfigError
from localize.swapf.observation import ObservationConfig
from localize.swapf.search import SearchConfig
from localize.swapf.sensor import SemanticSensorConfig
from localize.taxonomy import DEFAULT_UAV_TO_MAP, UAV_CLASSES


@dataclass
class InitConfig:
    """How the first particles are drawn (and recovery particles, which use the same sampler)."""

    # rings: where the map's ring class fractions match the frame's (rotation invariant, the default);
    # central: where the map's class is the frame centre's (the paper's semantic-aligned init); uniform
    mode: Literal["uniform", "central", "rings"] = "rings"
    semantic_fraction: float = 0.9  # the rest is uniform over the map (robust to a wrong match)
    grid_m: float = 4.0  # rings: grid cell of the map descriptor
    #: rings: radii (m on the ground) of the rings around a place whose class fractions are compared
    ring_edges_m: list[float] = field(default_factory=lambda: [0.0, 12.0, 30.0, 55.0, 85.0])
    top_fraction: float = 0.01  # rings: sample among this best-matching fraction of the grid cells,
    focus: float = 0.5  # and this share of them among the best focus_fraction of those (the true place
    focus_fraction: float = 0.03  # often ranks there: its right yaw is found sooner; swapf_accuracy.md)
    alt_layers: int = 8  # altitude unknown: particles split evenly over this many layers of [alt_min, alt_max]
    oversample: int = 4  # first frame and re-localization: weigh oversample x N candidates, keep N by resampling
    margin_m: float = 0.0  # keep uniformly drawn positions (initial and fresh poses) this far inside the map edge
    #: a prior on the start, e.g. the last GNSS fix before it was lost. Until the first confirmation,
    #: ``start_fraction`` of the first frame's candidates and of every fresh pose (reseeding, recovery) are
    #: drawn where it puts the vehicle (the start, Gaussian ``start_sigma_m``, carried along by the
    #: odometry and widened by the motion model's noise on the way: ``Localizer.prior_sigmas``), the rest
    #: as without it over the whole map; the look-alike probes are drawn there too,
    #: so a rival elsewhere does not hold up the confirmation, and the track search's hypotheses start
    #: from the same mixture (``Localizer.search_log_prior``). A start far outside its sigma can so be
    #: confirmed at a wrong place for some frames (benchmarks/results/swapf_start_prior.md). After the
    #: first confirmation the prior is history: a kidnapping is searched for over the whole map.
    #: The position in map metres [x, y] or, on a georeferenced map (pyproj), WGS84 [lon, lat] degrees;
    #: null for both = no position prior
    start_xy_m: Optional[list[float]] = None
    start_lonlat: Optional[list[float]] = None  # ... or [lon, lat] (see start_xy_m)
    start_sigma_m: float = 30.0  # the start prior's position std (m)
    #: the start heading (map yaw, degrees, clockwise from the map's up: on a rotated or UTM map, a true-north
    #: heading minus the grid's angle, as for the compass); null = unknown (uniform)
    start_yaw_deg: Optional[float] = None
    start_sigma_yaw_deg: float = 15.0  # the start heading's std (degrees)
    start_fraction: float = 0.9  # the share of the first candidates and fresh poses drawn from the start prior

    @property
    def has_start_prior(self) -> bool:
        return self.start_xy_m is not None or self.start_lonlat is not None or self.start_yaw_deg is not None

    def validate(self) -> None:
        if self.mode not in ("uniform", "central", "rings"):
            raise ConfigError(f"init.mode: got {self.mode!r}, expected 'uniform', 'central' or 'rings'")
        if not 0 <= self.semantic_fraction <= 1:
            raise ConfigError(f"init.semantic_fraction: got {self.semantic_fraction}, expected [0, 1]")
        if not 0 < self.top_fraction <= 1:
            raise ConfigError(f"init.top_fraction: got {self.top_fraction}, expected (0, 1]")
        if not 0 <= self.focus <= 1:
            raise ConfigError(f"init.focus: got {self.focus}, expected [0, 1]")
        if not 0 < self.focus_fraction <= 1:
            raise ConfigError(f"init.focus_fraction: got {self.focus_fraction}, expected (0, 1]")
        if self.grid_m <= 0:
            raise ConfigError(f"init.grid_m: got {self.grid_m}, expected > 0")
        e = self.ring_edges_m
        if len(e) < 2 or e[0] < 0 or any(b <= a for a, b in zip(e, e[1:])):
            raise ConfigError(f"init.ring_edges_m: got {e}, expected at least 2 increasing radii >= 0")
        if self.alt_layers < 1 or self.oversample < 1:
            raise ConfigError("init.alt_layers and init.oversample must be >= 1")
        if self.margin_m < 0:
            raise ConfigError(f"init.margin_m: got {self.margin_m}, expected >= 0")
        if self.start_xy_m is not None and self.start_lonlat is not None:
            raise ConfigError("init.start_xy_m and init.start_lonlat: got both, expected at most one (the same "
                              "start, in map metres or in WGS84 degrees)")
        for key in ("start_xy_m", "start_lonlat"):
            v = getattr(self, key)
            if v is not None and not _finite_pair(v):
                what = "[x, y] in map metres" if key == "start_xy_m" else "[lon, lat] in degrees"
                raise ConfigError(f"init.{key}: got {v}, expected two finite numbers {what}, or null")
        if self.start_lonlat is not None and not (-180 <= self.start_lonlat[0] <= 180 and -90 <= self.start_lonlat[1] <= 90):
            raise ConfigError(f"init.start_lonlat: got {self.start_lonlat}, expected [lon, lat] with lon in [-180, 180] "
                              "and lat in [-90, 90] (longitude first)")
        if self.start_yaw_deg is not None and not math.isfinite(self.start_yaw_deg):
            raise ConfigError(f"init.start_yaw_deg: got {self.start_yaw_deg}, expected a finite heading in degrees or null")
        if not (self.start_sigma_m > 0 and math.isfinite(self.start_sigma_m)):
            raise ConfigError(f"init.start_sigma_m: got {self.start_sigma_m}, expected a positive number of metres")
        if not (self.start_sigma_yaw_deg > 0 and math.isfinite(self.start_sigma_yaw_deg)):
            raise ConfigError(f"init.start_sigma_yaw_deg: got {self.start_sigma_yaw_deg}, expected a positive number "
                              "of degrees")
        if not 0 < self.start_fraction <= 1:
            raise ConfigError(f"init.start_fraction: got {self.start_fraction}, expected (0, 1] (the share of the "
                              "first candidates drawn around the start)")


def _finite_pair(v) -> bool:
    """Two finite real numbers (the Python API passes unchecked values; the schema checks a file's)."""
    try:
        return len(v) == 2 and all(isinstance(a, numbers.Real) and not isinstance(a, bool) and math.isfinite(a) for a in v)
    except TypeError:
        return False


@dataclass
class ConvergenceConfig:
    """Honest convergence and recovery: the estimate must beat look-alike poses elsewhere.

    When the cluster test passes, ``probe_positions`` poses drawn from the ring proposal (places
    whose semantics resemble the frame) at least ``probe_exclusion_m`` away, each at
    ``probe_yaws`` yaws, at the estimate's altitude (and, when the altitude is unknown, as many
    again at their best-matching altitude layer: a look-alike may see the frame at another scale),
    up to ``probe_own`` of the filter's own particles that far away (its other hypotheses), and the
    best ``probe_rivals`` look-alikes of the last probe, moved by the estimate's motion since (so a
    rival found once keeps being compared instead of depending on one frame's random draw), are
    scored; the log-likelihood margin of the estimate over the best of them is averaged over frames (EMA, ``evidence_decay``). Converged = cluster test and evidence >=
    ``evidence_min_nats``: over open land look-alikes match as well, so it is not converged.
    A multi-frame test also confirms: the estimate's log-likelihood summed over the last
    ``window_frames`` converged frames against the best look-alike's along its own track (each of the
    probe's kept look-alikes, refined locally, carried back through those frames with the estimate's
    motion in its own heading) reaches ``window_min_nats``, with the evidence at least
    ``window_evidence_nats``. A true pose beside a field of near matches wins each frame by only a few
    nats against the best of them, but a chance match of one frame falls behind along its track.
    A confirmation is withdrawn when the evidence falls to -``lost_nats`` / 2, unless it is held: the
    estimate's own fit has not dropped, its track over the last ``hold_frames`` converged frames still
    leads each kept look-alike's track (carried back as in the multi-frame test) by ``window_min_nats``,
    and the labels still fit the map at the estimate (the label fit below, the median of the held
    stretch's last three tested frames, at least ``label_fit_min``). A map error can make a look-alike
    fit a stretch of frames better while the track since the confirmation still tells them apart; after
    a kidnapping the old track leads too, but the labels no longer fit there. While held, a frame whose
    own fit collapses re-localizes (below) only if this test fails too: one poorly fitting frame in a
    changed stretch is not a kidnapping (benchmarks/results/swapf_accuracy.md).
    Lost = evidence <= -``lost_nats`` (a look-alike explains the frames better) and the estimate's own
    log-likelihood dropped ``lost_fit_drop_nats`` below its level while confident (e.g. after a
    kidnapping): the filter re-localizes (current particles pooled 50/50 with fresh candidates, some
    around the kept rivals and the rest drawn as when reseeding, below; weighed on the frame, resampled).
    The multi-frame test runs the other way too: an unconfirmed estimate (no fit level to trust) whose
    track trails the best look-alike's by ``window_lost_nats``, with the evidence negative, re-localizes
    the same way. A wrong compact cloud loses only a few nats a frame against its look-alikes, so the
    evidence alone took up to 20 frames to reach -``lost_nats`` (after a kidnapping, over open land). Not
    while the exhaustive track search runs: it is the map-wide test there, and a re-localization restarts it
    (with the rule, fewer kidnap runs re-converged in time: benchmarks/results/swapf_accuracy_search.md). While not
    converged (and, with ``reseed_on_fit_drop``, while a confirmed estimate's own fit has dropped
    ``lost_fit_drop_nats`` below its level: the cloud may be compact on a place it has left),
    ``reseed_fraction`` of them are redrawn each frame (sensor resetting): a share
    ``reseed_search_fraction`` of those around the best ``reseed_search_best`` of
    ``reseed_search_positions`` ring-proposal places x ``probe_yaws`` yaws scored on the frame (each refined
    as the look-alikes are, spread as the re-localization's rival candidates), the rest straight from
    the proposal. A fresh pose from the proposal has a random yaw, so it almost never lands within a few
    degrees of the true one: searched candidates find a place the ring index ranks first in a frame.

    While a compact cluster is not confirmed (never yet, or its fit collapsed), ``explore_fraction``
    of the particles are redrawn around the estimate each frame (``explore_xy_m``, ``explore_yaw_deg``)
    with total prior weight ``explore_weight``, so a cloud collapsed a few metres off the true pose
    finds it in a frame or two instead of diffusing there.

    When the estimate lands more than ``probe_exclusion_m`` from where the estimate of the last kept
    frame has since flown (dead-reckoned with the telemetry), another cluster won: the confirmation,
    the fit level, the kept frames, the rivals and any positive evidence were the old track's and
    start over (negative evidence is kept: the jump says nothing for the new place; but the jump's own
    frame does not re-localize for want of a fit level).

    The look-alike test is relative. On every ``label_fit_every``-th frame of a converged stretch (from its
    first) the labels' fit at the estimate is also measured absolutely (:mod:`localize.swapf.labelfit`):
    the share of the samples on the map whose class lies within ``label_fit_tol_m`` of their projected
    point, as kappa against fixed poses over the map (1 = all agree, 0 = chance; diagnostics.csv
    ``label_fit``; a view mostly off the map is not measured, and a tolerance of the distance cap or more
    turns the check off, with a warning). When the median of the stretch's last 10 measurements (5 at
    least; a re-localization or a jump starts a stretch over) falls below ``label_fit_min``, a warning says the confirmed pose may be wrong: labels that suit
    the imagery give about 0.6 at right poses; a poorly trained segmenter's (or one of another domain's)
    0.1-0.2 at the wrong places they were confirmed on. With ``label_fit_withhold`` (default) the frames are
    also reported not converged for as long as that median stays below ``label_fit_min``; the poses are still
    given: a claim the labels do not back is not made. The filter and the look-alike test go on as before
    (the stretch is still theirs), so the check changes only what is claimed.
    """

    enabled: bool = True  # false: converged = the cluster test alone (no look-alike test, re-seeding or re-localization)
    probe_positions: int = 96  # look-alike places drawn from the ring proposal per probe
    probe_yaws: int = 12  # headings scored at each of them (12: 30 deg apart)
    probe_exclusion_m: float = 50.0  # a look-alike lies at least this far from the estimate
    probe_own: int = 256  # the filter's own particles that far away are probes too (its other hypotheses)
    probe_rivals: int = 8  # the best this many look-alikes are kept and probed again, moved with the estimate
    relocalize_rival_fraction: float = 0.125  # re-localizing: this fraction of the candidates around the rivals,
    relocalize_rival_xy_m: float = 3.0  # spread by this position std
    relocalize_rival_yaw_deg: float = 3.0  # and this yaw std
    explore_fraction: float = 0.1  # converged but unconfirmed: this fraction redrawn around the estimate,
    explore_xy_m: float = 10.0  # with this position std
    explore_yaw_deg: float = 5.0  # and this yaw std
    explore_weight: float = 0.05  # and total prior weight
    window_frames: int = 8  # multi-frame test over the last this many converged frames (0 = off)
    window_min_frames: int = 4  # the multi-frame test runs once this many frames are kept (1..window_frames)
    window_min_nats: float = 18.0  # it confirms when the summed margin reaches this (nats)
    window_evidence_nats: float = 3.0  # ... with the per-frame evidence at least this (nats)
    #: the same test the other way: an unconfirmed estimate whose track trails the best look-alike's by this
    #: much, with negative evidence, re-localizes (0 = off: only the evidence's lost_nats does; off while the
    #: track search runs, which is the map-wide test there)
    window_lost_nats: float = 18.0
    hold_frames: int = 30  # a confirmed estimate keeps its confirmation through negative evidence while its track
    #   over the last this many converged frames leads every kept look-alike's by window_min_nats and its
    #   labels fit (label_fit_min) (0 = off)
    window_refine: int = 32  # each look-alike refined as the best of itself and this many jittered copies
    window_refine_xy_m: float = 4.0  # (position std)
    window_refine_yaw_deg: float = 8.0  # (yaw std: the probes' yaw step is 30 deg)
    evidence_decay: float = 0.7  # the evidence: EMA of the per-frame margin over the best look-alike, this decay
    evidence_min_nats: float = 6.0  # converged = the cluster test and an evidence of at least this (nats)
    lost_nats: float = 20.0  # lost when the evidence falls to -lost_nats (a look-alike explains the frames better)
    lost_fit_drop_nats: float = 40.0  # ... and the estimate's own fit fell this far below its level while
    #   confident: after a kidnapping nothing matches any more; in an ambiguous stretch it still does
    reseed_fraction: float = 0.05  # not converged: this fraction of the particles redrawn each frame (sensor resetting)
    reseed_on_fit_drop: bool = True  # ... also while a confirmed estimate's own fit has dropped (a kidnapping)
    reseed_search_fraction: float = 0.5  # of the reseeded particles, this share around yaw-searched candidates
    reseed_search_positions: int = 200  # ring-proposal places scored at probe_yaws yaws each (cost while spread)
    reseed_search_best: int = 16  # the best this many candidates are refined and reseeded around
    probe_every: int = 5  # once the evidence exceeds 3 x evidence_min_nats, probe only every this many frames
    #   (and at once whenever the estimate's own fit drops lost_fit_drop_nats below its level)
    label_fit_min: float = 0.2  # warn (and withhold the claim: label_fit_withhold) when the labels' fit at the
    #   confirmed estimate (kappa) stays below this (0 = off); a held confirmation (hold_frames) needs a label
    #   fit of at least this on its frame (also at 0; a view mostly off the map, whose fit is not measured,
    #   holds nothing)
    label_fit_withhold: bool = True  # a confirmed frame is reported not converged while the warning's median (its
    #   stretch's last 10 label-fit measurements, 5 at least) is below label_fit_min (false, or enabled false:
    #   the warning alone)
    label_fit_tol_m: float = 3.0  # a sample agrees when its class lies within this distance of its projected point
    label_fit_every: int = 3  # measure it every this many converged frames
    #: the reported covariance also holds how far the estimate has moved against the odometry over its last
    #: this many compact frames (their estimates dead-reckoned to now; :class:`localize.estimate.OdometryConsistency`):
    #: labels misread for a stretch drag a tight cloud off the truth. 0 = off (the cluster's spread and the
    #: estimator's floor alone). The particles and every decision are the same either way
    consistency_frames: int = 10

    def validate(self) -> None:
        if self.probe_every < 1:
            raise ConfigError(f"convergence.probe_every: got {self.probe_every}, expected >= 1")
        if isinstance(self.consistency_frames, bool) or self.consistency_frames < 0:
            raise ConfigError(f"convergence.consistency_frames: got {self.consistency_frames}, expected an integer >= 0 "
                              "(0 = off)")
        if not 0 <= self.label_fit_min < 1 or self.label_fit_tol_m < 0 or self.label_fit_every < 1:
            raise ConfigError(f"convergence.label_fit_min / label_fit_tol_m / label_fit_every: got {self.label_fit_min} / "
                              f"{self.label_fit_tol_m} / {self.label_fit_every}, expected [0, 1) / >= 0 / >= 1")
        if not 0 <= self.reseed_search_fraction <= 1:
            raise ConfigError(f"convergence.reseed_search_fraction: got {self.reseed_search_fraction}, expected [0, 1]")
        if self.reseed_search_positions < 0 or self.reseed_search_best < 1:
            raise ConfigError(f"convergence.reseed_search_positions / reseed_search_best: got "
                              f"{self.reseed_search_positions} / {self.reseed_search_best}, expected >= 0 / >= 1")
        if not 0 <= self.relocalize_rival_fraction <= 1:
            raise ConfigError(f"convergence.relocalize_rival_fraction: got {self.relocalize_rival_fraction}, expected [0, 1]")
        if self.relocalize_rival_xy_m < 0 or self.relocalize_rival_yaw_deg < 0:
            raise ConfigError("convergence.relocalize_rival_xy_m and convergence.relocalize_rival_yaw_deg must be >= 0")
        if not 0 <= self.explore_fraction < 1:
            raise ConfigError(f"convergence.explore_fraction: got {self.explore_fraction}, expected [0, 1)")
        if not 0 < self.explore_weight < 1:
            raise ConfigError(f"convergence.explore_weight: got {self.explore_weight}, expected (0, 1)")
        if self.explore_xy_m < 0 or self.explore_yaw_deg < 0:
            raise ConfigError("convergence.explore_xy_m and convergence.explore_yaw_deg must be >= 0")
        if self.window_frames < 0 or self.window_refine < 0:
            raise ConfigError(f"convergence.window_frames / window_refine: got {self.window_frames} / "
                              f"{self.window_refine}, expected >= 0")
        if self.hold_frames < 0:
            raise ConfigError(f"convergence.hold_frames: got {self.hold_frames}, expected >= 0")
        if self.window_frames > 0 and not 1 <= self.window_min_frames <= self.window_frames:
            raise ConfigError(f"convergence.window_min_frames: got {self.window_min_frames}, expected 1 to "
                              f"window_frames ({self.window_frames})")
        if self.window_refine_xy_m < 0 or self.window_refine_yaw_deg < 0:
            raise ConfigError("convergence.window_refine_xy_m and convergence.window_refine_yaw_deg must be >= 0")
        if self.probe_rivals < 0:
            raise ConfigError(f"convergence.probe_rivals: got {self.probe_rivals}, expected >= 0")
        if self.probe_own < 0:
            raise ConfigError(f"convergence.probe_own: got {self.probe_own}, expected >= 0")
        if self.probe_positions < 1 or self.probe_yaws < 1:
            raise ConfigError("convergence.probe_positions and convergence.probe_yaws must be >= 1")
        if not 0 <= self.reseed_fraction <= 1:
            raise ConfigError(f"convergence.reseed_fraction: got {self.reseed_fraction}, expected [0, 1]")
        if self.lost_nats < 0:
            raise ConfigError(f"convergence.lost_nats: got {self.lost_nats}, expected >= 0")
        if self.window_lost_nats < 0:
            raise ConfigError(f"convergence.window_lost_nats: got {self.window_lost_nats}, expected >= 0 (0 = off)")
        # thresholds of the look-alike test: at 0 or below any compact cluster would be confirmed, and a
        # negative fit drop would count every frame as a drop (probing and re-localizing on each)
        for name in ("evidence_min_nats", "window_min_nats", "lost_fit_drop_nats"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"convergence.{name}: got {getattr(self, name)}, expected > 0")
        if self.window_evidence_nats < 0:
            raise ConfigError(f"convergence.window_evidence_nats: got {self.window_evidence_nats}, expected >= 0")
        if not 0 <= self.evidence_decay < 1:
            raise ConfigError(f"convergence.evidence_decay: got {self.evidence_decay}, expected [0, 1)")
        if self.probe_exclusion_m <= 0:
            raise ConfigError(f"convergence.probe_exclusion_m: got {self.probe_exclusion_m}, expected > 0")


@dataclass
class LocalizeConfig:
    # recovery: SWA-PF's look-alike test (convergence.*) replaces AMCL's likelihood averages by default
    filter: FilterConfig = field(default_factory=lambda: FilterConfig(tempering_ess=0.3, recovery=False, inject_weight=0.01))
    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SemanticSensorConfig = field(default_factory=SemanticSensorConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    init: InitConfig = field(default_factory=InitConfig)
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    uav_classes: list[str] = field(default_factory=lambda: list(UAV_CLASSES))  # the label frames' classes (ids in order)
    #: UAV class -> map class it is compared with; null = not used; auto = the map's class of that name, if it
    #: has one (e.g. water), else not used. A partial mapping keeps the other classes' defaults
    mapping: dict[str, Optional[str]] = field(default_factory=lambda: dict(DEFAULT_UAV_TO_MAP))
    use_telemetry_alt: bool = True  # use the telemetry's alt column when it has one
    use_compass: bool = False  # use the telemetry's yaw column as a compass measurement
    compass_sigma_deg: float = 10.0  # use_compass: the compass's noise (degrees)
    snapshot_frames: int = 4  # particle clouds kept for the trajectory plot
    snapshot_particles: int = 400  # particles drawn per kept cloud

    def __post_init__(self) -> None:
        # a partial mapping (``--set mapping.vehicle=null``, or a config naming a few classes) overrides
        # those entries; the other UAV classes keep their default targets (in a copy: the caller's dict is theirs)
        self.mapping = dict(self.mapping)
        for c in self.uav_classes:
            if c not in self.mapping and c in DEFAULT_UAV_TO_MAP:
                self.mapping[c] = DEFAULT_UAV_TO_MAP[c]

    def validate(self) -> None:
        for name in ("filter", "motion", "sensor", "observation", "init", "convergence", "search"):
            try:
                getattr(self, name).validate()
            except ConfigError as e:
                msg = str(e)
                raise ConfigError(msg if msg.startswith(name) else f"{name}: {msg}") from None
        if self.search.enabled and self.sensor.likelihood != "gaussian":
            raise ConfigError(f"search.enabled: the track search scores with the gaussian likelihood; got "
                              f"sensor.likelihood {self.sensor.likelihood!r} (set search.enabled: false)")
        if len(set(self.uav_classes)) != len(self.uav_classes) or not self.uav_classes:
            raise ConfigError(f"uav_classes: got {self.uav_classes}, expected distinct class names")
        if self.compass_sigma_deg <= 0:
            raise ConfigError(f"compass_sigma_deg: got {self.compass_sigma_deg}, expected > 0")
        if self.snapshot_frames < 0 or self.snapshot_particles < 1:
            raise ConfigError(f"snapshot_frames / snapshot_particles: got {self.snapshot_frames} / "
                              f"{self.snapshot_particles}, expected >= 0 / >= 1")


__all__ = ["ConvergenceConfig", "InitConfig", "LocalizeConfig", "EstimatorConfig", "SearchConfig"]
