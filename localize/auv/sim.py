"""AUV simulation: planned trajectory, noisy odometry, and the Monte Carlo comparison of two filters.

Each run r draws its odometry noise, initial particles and filter randomness from
``SeedSequence([seed, r])``; the semantic and the geometric variant of a run use the same streams on
the same arena and trajectory, so they differ only in their sensor. Both run the core
:class:`~localize.filter.ParticleFilter` with a planar :class:`~localize.motion.MotionModel`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Literal, Optional

import numpy as np

from localize.auv.detector import DetectorConfig, ObjectDetector
from localize.auv.sensors import (ObjectLikelihoodConfig, ObjectSensorModel, RangeScanner, ScanLikelihoodConfig,
                                  ScannerConfig, ScanSensorModel)
from localize.auv.world import CLASSES, ArenaConfig, Catalog, _point_polyline_distance, generate_arena, read_catalog
from localize.estimate import EstimatorConfig, weighted_stats
from localize.filter import FilterConfig, ParticleFilter
from localize.motion import Control, MotionConfig, MotionModel
from localize.schema import ConfigError

VARIANTS = ("semantic", "geometric")


# --------------------------------------------------------------------------- configuration
@dataclass
class TrajectoryConfig:
    """A planned path followed by a heading controller (metres, seconds)."""

    kind: Literal["lawnmower", "loop"] = "lawnmower"  # lanes back and forth, or a loop round the arena
    margin: float = 6.0  # distance of the path from the arena's border
    lane_spacing: float = 12.0  # lawnmower: distance between lanes
    speed: float = 1.25  # m/s forward
    dt: float = 1.0  # s between steps (one sensor scan per step)
    heading_gain: float = 1.0  # 1/s, yaw rate per radian of heading error
    max_yaw_rate_deg: float = 30.0  # deg/s
    accept_radius: float = 1.5  # m: a waypoint is reached within this distance
    max_steps: int = 400  # the trajectory ends here if its waypoints are not all reached

    def validate(self) -> None:
        if self.kind not in ("lawnmower", "loop"):
            raise ConfigError(f"trajectory.kind: got {self.kind!r}, expected 'lawnmower' or 'loop'")
        if self.speed <= 0 or self.dt <= 0 or self.lane_spacing <= 0 or self.margin < 0:
            raise ConfigError("trajectory.speed, dt and lane_spacing must be > 0, margin >= 0")
        if self.heading_gain <= 0 or self.max_yaw_rate_deg <= 0 or self.accept_radius <= 0 or self.max_steps < 1:
            raise ConfigError("trajectory.heading_gain, max_yaw_rate_deg, accept_radius must be > 0, max_steps >= 1")


@dataclass
class OdometryConfig:
    """Zero-mean noise of the simulated odometry (DVL velocities and gyro yaw rate)."""

    sigma_v: float = 0.03  # m/s on vx and vy
    sigma_yaw_rate_deg: float = 0.3  # deg/s

    def validate(self) -> None:
        if self.sigma_v < 0 or self.sigma_yaw_rate_deg < 0:
            raise ConfigError("odometry.sigma_v and sigma_yaw_rate_deg must be >= 0")


@dataclass
class AuvMotionConfig(MotionConfig):
    """The core motion model with noise sized for a DVL-aided AUV (m/s, rad/s; no altitude)."""

    sigma_v: float = 0.035
    sigma_v_frac: float = 0.02
    sigma_yaw_rate: float = 0.01
    sigma_xy_walk: float = 0.01
    sigma_yaw_walk: float = 0.005
    # the planar model has no altitude: these keys of the core's config are not the AUV's (unknown keys in
    # its YAML, left out of the written config.yaml)
    sigma_alt_walk: float = field(default=0.06, init=False, repr=False)
    sigma_alt_meas: float = field(default=2.0, init=False, repr=False)
    alt_min: float = field(default=100.0, init=False, repr=False)
    alt_max: float = field(default=600.0, init=False, repr=False)


@dataclass
class AuvEstimatorConfig(EstimatorConfig):
    """The core estimator at the scale of a 50 m arena."""

    eps_m: float = 1.0
    compact_m: float = 3.0
    converge_spread_m: float = 0.5
    cov_floor_m: float = 0.02


@dataclass
class AuvFilterConfig(FilterConfig):
    n_particles: int = 500
    recovery: bool = False  # tracking from a rough initial fix; enable for kidnapping experiments
    kld_bin_alt: float = field(default=20.0, init=False, repr=False)  # no altitude (see AuvMotionConfig)
    estimator: AuvEstimatorConfig = field(default_factory=AuvEstimatorConfig)


@dataclass
class AuvSimConfig:
    """Everything ``swapf auv-sim`` runs (see configs/auv/default.yaml)."""

    runs: int = 100  # Monte Carlo runs per variant (one arena; both variants of a run share its random streams)
    seed: int = 0  # the arena's and the runs' seed (run r: SeedSequence([seed, r]))
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))  # semantic (objects), geometric (scan)
    #: an object catalog CSV (class,x,y,heading,length,width: what auv-sim writes) to use instead of a
    #: generated arena; its objects must lie inside arena.size_x x arena.size_y, clear of the planned path
    catalog: Optional[str] = None
    init: Literal["gaussian", "uniform"] = "gaussian"  # prior: around the true start, or the whole arena
    init_sigma_xy: float = 1.5  # m
    init_sigma_yaw_deg: float = 10.0  # gaussian: the prior's yaw std (degrees)
    arena: ArenaConfig = field(default_factory=ArenaConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    objects: ObjectLikelihoodConfig = field(default_factory=ObjectLikelihoodConfig)
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    scan: ScanLikelihoodConfig = field(default_factory=ScanLikelihoodConfig)
    motion: AuvMotionConfig = field(default_factory=AuvMotionConfig)
    filter: AuvFilterConfig = field(default_factory=AuvFilterConfig)
    #: the end-of-run fit test (localize.auv.sim.fit_z): a run counts as converged at its end only when its estimate is
    #: compact and its last ``fit_window`` observations are as likely at the estimate as the filter's own sensor
    #: model expects (z >= -fit_z_min over ``fit_samples`` simulated observations a step); a compact cloud on a
    #: wrong place explains the data worse. fit_window 0: compactness alone
    fit_window: int = 20
    fit_samples: int = 40  # observations simulated per step of the window, at the estimate, from the likelihood's belief
    fit_z_min: float = 3.0  # how many standard deviations below the expected fit a run may lie and still pass

    def validate(self) -> None:
        if self.runs < 1:
            raise ConfigError(f"runs: got {self.runs}, expected >= 1")
        if self.fit_window < 0 or self.fit_samples < 2 or self.fit_z_min <= 0:
            raise ConfigError(f"fit_window / fit_samples / fit_z_min: got {self.fit_window} / {self.fit_samples} / "
                              f"{self.fit_z_min}, expected >= 0 / >= 2 / > 0")
        if self.seed < 0:
            raise ConfigError(f"seed: got {self.seed}, expected >= 0")
        if self.init not in ("gaussian", "uniform"):
            raise ConfigError(f"init: got {self.init!r}, expected 'gaussian' or 'uniform'")
        bad = [v for v in self.variants if v not in VARIANTS]
        if bad or not self.variants:
            raise ConfigError(f"variants: got {self.variants}, expected a non-empty list from {list(VARIANTS)}")
        if len(set(self.variants)) != len(self.variants):
            raise ConfigError(f"variants: got {self.variants}, expected each variant at most once")
        if self.init_sigma_xy < 0 or self.init_sigma_yaw_deg < 0:
            raise ConfigError("init_sigma_xy and init_sigma_yaw_deg must be >= 0")
        for sub in (self.arena, self.trajectory, self.odometry, self.detector, self.objects, self.scanner, self.scan,
                    self.motion, self.filter):
            sub.validate()


def model_mismatch(cfg: AuvSimConfig) -> list[str]:
    """Where the object likelihood's belief about the detector (``objects.*``) differs from the simulated
    detector (``detector.*``) in what it can see: field of view and range window. A deliberate mismatch is a
    robustness experiment; an accidental one (one section edited, not the other) silently costs accuracy."""
    out = []
    for key in ("fov_deg", "min_range", "max_range"):
        a, b = getattr(cfg.objects, key), getattr(cfg.detector, key)
        if a != b:
            out.append(f"objects.{key} is {a:g} but detector.{key} is {b:g}: the likelihood assumes a detector that "
                       f"sees other than the simulated one (set both to compare like with like)")
    return out


# --------------------------------------------------------------------------- trajectory
def waypoints(cfg: TrajectoryConfig, size_x: float, size_y: float) -> np.ndarray:
    """(W, 2) waypoints of the planned path (m)."""
    x0, x1, y0, y1 = cfg.margin, size_x - cfg.margin, cfg.margin, size_y - cfg.margin
    if x1 <= x0 or y1 <= y0:
        raise ConfigError(f"trajectory.margin: {cfg.margin} m leaves no room in a {size_x} x {size_y} m arena")
    if cfg.kind == "loop":
        return np.array([[x0, y1], [x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    lanes = np.arange(y1, y0 - 1e-9, -cfg.lane_spacing)  # start at the bottom, sweep upwards
    pts = []
    for i, y in enumerate(lanes):
        pts += [[x0, y], [x1, y]] if i % 2 == 0 else [[x1, y], [x0, y]]
    return np.asarray(pts, float)


@dataclass
class Trajectory:
    """True poses (T + 1, 3) and true controls (T, 3) = vx, vy (m/s), yaw_rate (rad/s); step dt (s)."""

    poses: np.ndarray
    controls: np.ndarray
    dt: float
    waypoints: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])


def plan_trajectory(cfg: TrajectoryConfig, size_x: float, size_y: float) -> Trajectory:
    """Follow the waypoints with a saturated proportional heading controller (deterministic).

    The vehicle moves dt * speed along its yaw, then turns by yaw_rate dt (the core's motion model).
    """
    cfg.validate()
    wp = waypoints(cfg, size_x, size_y)
    d0 = wp[1] - wp[0]
    pose = np.array([wp[0, 0], wp[0, 1], math.atan2(d0[0], -d0[1])])
    poses, controls = [pose.copy()], []
    target, budget = 1, 0
    max_rate = math.radians(cfg.max_yaw_rate_deg)
    radius = cfg.speed / max_rate  # the tightest turn the controller can fly
    for step in range(cfg.max_steps):
        reached = target
        while target < len(wp) and np.hypot(*(wp[target] - pose[:2])) < cfg.accept_radius:
            target += 1
        if target >= len(wp):
            break
        if target != reached or step == 0:  # a new leg: twice the time of the leg flown straight after a U-turn
            leg = float(np.hypot(*(wp[target] - pose[:2])))
            budget = step + 2 * math.ceil((leg + math.pi * radius) / (cfg.speed * cfg.dt)) + 10
        elif step > budget:
            lanes = f" (lane_spacing {cfg.lane_spacing:g} m)" if cfg.kind == "lawnmower" else ""
            raise ConfigError(
                f"trajectory: the vehicle circles waypoint {target} ({wp[target, 0]:g}, {wp[target, 1]:g}) m without "
                f"coming within accept_radius ({cfg.accept_radius:g} m) of it: a step (speed x dt = "
                f"{cfg.speed * cfg.dt:.2f} m) can pass it, and its tightest turn (speed / max_yaw_rate_deg = "
                f"{radius:.2f} m in radius) may be too wide for the path{lanes}; raise accept_radius or "
                "max_yaw_rate_deg, or lower speed or dt")
        d = wp[target] - pose[:2]
        err = (math.atan2(d[0], -d[1]) - pose[2] + math.pi) % (2 * math.pi) - math.pi
        rate = float(np.clip(cfg.heading_gain * err, -max_rate, max_rate))
        v = cfg.speed
        pose = pose + np.array([cfg.dt * v * math.sin(pose[2]), -cfg.dt * v * math.cos(pose[2]), rate * cfg.dt])
        pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi
        poses.append(pose.copy())
        controls.append([v, 0.0, rate])
    if not controls:
        raise ConfigError(f"trajectory.margin: {cfg.margin} m leaves a path shorter than trajectory.accept_radius "
                          f"({cfg.accept_radius} m) in a {size_x} x {size_y} m arena: no step to simulate")
    poses = np.asarray(poses)
    lo, hi = poses[:, :2].min(0), poses[:, :2].max(0)
    if np.any(lo < 0) or hi[0] > size_x or hi[1] > size_y:
        raise ConfigError(
            f"trajectory: the path leaves the {size_x:g} x {size_y:g} m arena (x {lo[0]:.1f}..{hi[0]:.1f}, "
            f"y {lo[1]:.1f}..{hi[1]:.1f} m): its turns, {radius:.2f} m in radius at the tightest (speed / "
            f"max_yaw_rate_deg), overshoot trajectory.margin ({cfg.margin:g} m); raise margin or max_yaw_rate_deg")
    return Trajectory(poses, np.asarray(controls).reshape(-1, 3), cfg.dt, wp)


# --------------------------------------------------------------------------- the world of a simulation
@dataclass
class World:
    catalog: Catalog
    trajectory: Trajectory
    size: tuple[float, float]


def build_world(cfg: AuvSimConfig) -> World:
    """The arena (seeded by cfg.seed) around the planned trajectory, which it keeps clear; or the
    catalog file ``cfg.catalog``, checked to lie inside the arena and off the path."""
    traj = plan_trajectory(cfg.trajectory, cfg.arena.size_x, cfg.arena.size_y)
    if cfg.catalog is None:
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2**31 - 1]))  # apart from the run streams
        cat = generate_arena(cfg.arena, rng, path=traj.poses[:, :2])
    else:
        cat = read_catalog(cfg.catalog)
        check_catalog(cat, cfg, traj, cfg.catalog)
    return World(cat, traj, (cfg.arena.size_x, cfg.arena.size_y))


def check_catalog(cat: Catalog, cfg: AuvSimConfig, traj: Trajectory, source: str) -> None:
    """A catalog file's objects must lie inside the arena (the uniform prior and the plots span it) and
    clear of the planned path (the vehicle would drive through a structure)."""
    sx, sy = cfg.arena.size_x, cfg.arena.size_y
    prims = cat.primitives()
    # each object's footprint extent (its circles and segments; the bounding circle would refuse a long
    # object lying along the arena's edge)
    lo, hi = np.full((len(cat.cls), 2), np.inf), np.full((len(cat.cls), 2), -np.inf)
    c, s = prims.circles, prims.segments
    for k, a, b in ((prims.circle_obj, c[:, :2] - c[:, 2:3], c[:, :2] + c[:, 2:3]),
                    (prims.segment_obj, np.minimum(s[:, :2], s[:, 2:]), np.maximum(s[:, :2], s[:, 2:]))):
        np.minimum.at(lo, k, a)
        np.maximum.at(hi, k, b)
    out = np.flatnonzero((lo[:, 0] < 0) | (lo[:, 1] < 0) | (hi[:, 0] > sx) | (hi[:, 1] > sy))
    if out.size:
        k = int(out[0])
        raise ConfigError(f"{source}: object {k + 1} (data row {k + 1}, {CLASSES[int(cat.cls[k])]} at "
                          f"({cat.xy[k, 0]:g}, {cat.xy[k, 1]:g}) m) reaches outside the {sx:g} x {sy:g} m arena; "
                          f"{out.size} object(s) do; set arena.size_x / size_y to cover the catalog")
    path = traj.poses[:, :2]
    hit = []
    for (cx, cy, cr), k in zip(prims.circles, prims.circle_obj):
        # against the polyline, not its poses: a pillar between two poses (1.25 m apart) is in the way too
        if _point_polyline_distance(np.array([cx, cy]), path) < cr:
            hit.append(int(k))
    for (x0, y0, x1, y1), k in zip(prims.segments, prims.segment_obj):
        if _path_crosses_segment(path, np.array([x0, y0]), np.array([x1, y1])):
            hit.append(int(k))
    if hit:
        k = min(hit)
        raise ConfigError(f"{source}: the planned path runs through object {k + 1} (data row {k + 1}, "
                          f"{CLASSES[int(cat.cls[k])]} at ({cat.xy[k, 0]:g}, {cat.xy[k, 1]:g}) m); "
                          f"{len(set(hit))} object(s) are in its way; move them or change trajectory.*")


def _path_crosses_segment(path: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> bool:
    """Whether the polyline ``path`` (P, 2) crosses or touches segment p0-p1."""
    a, b = path[:-1], path[1:]

    def cross(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    def on(q, u, v):  # q on segment u-v, given the three are collinear: inside its bounding box
        return ((np.minimum(u[..., 0], v[..., 0]) <= q[..., 0]) & (q[..., 0] <= np.maximum(u[..., 0], v[..., 0]))
                & (np.minimum(u[..., 1], v[..., 1]) <= q[..., 1]) & (q[..., 1] <= np.maximum(u[..., 1], v[..., 1])))

    q0, q1 = np.broadcast_to(p0, a.shape), np.broadcast_to(p1, a.shape)
    d1, d2 = cross(q0, q1, a), cross(q0, q1, b)
    d3, d4 = cross(a, b, q0), cross(a, b, q1)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    # touching or collinear: an endpoint on the other segment (a pipe on a lane's line but beyond its end
    # is not in the way; the sign test alone said it was)
    touch = (((d1 == 0) & on(a, q0, q1)) | ((d2 == 0) & on(b, q0, q1))
             | ((d3 == 0) & on(q0, a, b)) | ((d4 == 0) & on(q1, a, b)))
    return bool(np.any(proper | touch))


def run_streams(seed: int, run: int) -> dict[str, np.random.Generator]:
    """The independent random streams of one run (shared by both variants)."""
    names = ("odometry", "sensor", "init", "filter", "fit")  # spawned in order: a new name at the end leaves the rest
    return {k: np.random.default_rng(s) for k, s in zip(names, np.random.SeedSequence([seed, run]).spawn(len(names)))}


def noisy_odometry(traj: Trajectory, cfg: OdometryConfig, rng: np.random.Generator) -> list[Control]:
    """Measured controls: the true ones plus zero-mean Gaussian noise."""
    n = traj.n_steps
    noise = rng.standard_normal((n, 3)) * np.array([cfg.sigma_v, cfg.sigma_v, math.radians(cfg.sigma_yaw_rate_deg)])
    u = traj.controls + noise
    return [Control(float(a), float(b), float(c)) for a, b, c in u]


def initial_particles(cfg: AuvSimConfig, start: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    if cfg.init == "uniform":
        return uniform_poses(n, rng, cfg.arena.size_x, cfg.arena.size_y)
    s = np.empty((n, 3))
    s[:, :2] = start[:2] + cfg.init_sigma_xy * rng.standard_normal((n, 2))
    s[:, 2] = (start[2] + math.radians(cfg.init_sigma_yaw_deg) * rng.standard_normal(n) + np.pi) % (2 * np.pi) - np.pi
    return s


def uniform_poses(n: int, rng: np.random.Generator, size_x: float, size_y: float) -> np.ndarray:
    """(n, 3) poses uniform over the arena and all headings (the recovery sampler)."""
    return np.stack([rng.uniform(0, size_x, n), rng.uniform(0, size_y, n), rng.uniform(-np.pi, np.pi, n)], 1)


# --------------------------------------------------------------------------- one run
@dataclass
class RunResult:
    """Per-step series of one run (T,), and the filter's wall time (s, steps only)."""

    variant: str
    run: int
    error: np.ndarray  # m, |estimate - truth| in x, y
    yaw_error: np.ndarray  # rad, absolute
    variance: np.ndarray  # m^2, weighted variance of the particles' x, y (trace) after the step
    ess: np.ndarray
    converged: np.ndarray  # the estimator's claim per step: a compact, heavy cluster
    time_s: float
    fit_z: float = math.nan  # the end-of-run fit test's z (fit_z); NaN when it was off (fit_window 0)
    fit_passed: bool = True  # fit_z >= -fit_z_min (True when the test was off)
    truth_in_ellipse: bool = False  # the true final position inside the final estimate's 95 % ellipse
    fit_time_s: float = 0.0  # the fit test's wall time (not in time_s)

    @property
    def final_error(self) -> float:
        return float(self.error[-1])

    @property
    def final_converged(self) -> bool:
        """Converged at the end: compact and through the fit test."""
        return bool(self.converged[-1]) and self.fit_passed


def make_sensor(world: World, cfg: AuvSimConfig, variant: str):
    """(sensor model, observation simulator(pose, rng)) of a variant."""
    if variant == "semantic":
        det = ObjectDetector(world.catalog, cfg.detector)
        return ObjectSensorModel(world.catalog, cfg.objects), det.detect
    if variant == "geometric":
        scanner = RangeScanner(world.catalog.primitives(), cfg.scanner)
        return ScanSensorModel(scanner, cfg.scan), scanner.scan
    raise ValueError(f"unknown variant {variant!r}; expected one of {list(VARIANTS)}")


def belief_observer(world: World, cfg: AuvSimConfig, variant: str) -> Callable[[np.ndarray, np.random.Generator], object]:
    """An observation simulator ``(pose, rng) -> observation`` of the sensor as the variant's likelihood believes
    it to be (its noise, detection, confusion and clutter settings; the simulated sensor's geometry), for the
    fit test: what the filter itself expects to see from a pose."""
    if variant == "semantic":
        o = cfg.objects
        return ObjectDetector(world.catalog, replace(
            cfg.detector, fov_deg=o.fov_deg, min_range=o.min_range, max_range=o.max_range, p_detect=o.p_detect,
            p_correct_class=o.p_correct_class, sigma_range=o.sigma_range, sigma_bearing_deg=o.sigma_bearing_deg,
            clutter_rate=o.clutter_rate, occlusion=False)).detect  # the likelihood does not model occlusion
    if variant == "geometric":
        s = cfg.scan
        return RangeScanner(world.catalog.primitives(), replace(cfg.scanner, sigma_range=s.sigma_range,
                                                                p_random=s.w_random, p_dropout=s.w_max)).scan
    raise ValueError(f"unknown variant {variant!r}; expected one of {list(VARIANTS)}")


def fit_z(model, simulate: Callable, poses: list[np.ndarray], observations: list, samples: int,
          rng: np.random.Generator) -> float:
    """How well the observations fit the poses, in standard deviations of what the sensor model expects.

    A posterior predictive check: the summed log-likelihood of each observation at its pose, against the
    mean and variance of that sum over ``samples`` observations a pose drawn from ``simulate`` (the
    model's own belief, :func:`belief_observer`), the steps taken as independent. Near 0 or above when the
    poses are right (above when the likelihood's noise is wider than the sensor's); far below for a
    compact cloud on a wrong place, which expects objects or surfaces that are not seen, or sees what it
    cannot explain. 0 when the model expects one value only (nothing in reach) and the data give it.
    """
    total = mean = var = 0.0
    for pose, obs in zip(poses, observations):
        s = np.asarray(pose, float)[None]
        total += float(model.log_likelihood(s, obs)[0])
        sim = np.array([float(model.log_likelihood(s, simulate(pose, rng))[0]) for _ in range(samples)])
        mean += float(sim.mean())
        var += float(sim.var(ddof=1))
    if total == -math.inf:  # an observation the model calls impossible at the estimate
        return -math.inf
    if var > 0 and math.isfinite(mean):
        return (total - mean) / math.sqrt(var)
    return 0.0 if total >= mean - 1e-9 else -math.inf


def simulate_run(world: World, cfg: AuvSimConfig, variant: str, run: int, sensor=None, belief=None) -> RunResult:
    """One Monte Carlo run of one variant; deterministic given (cfg.seed, run). ``belief``: the fit test's
    observation simulator (default :func:`belief_observer`)."""
    streams = run_streams(cfg.seed, run)
    traj = world.trajectory
    model, observe = sensor if sensor is not None else make_sensor(world, cfg, variant)
    controls = noisy_odometry(traj, cfg.odometry, streams["odometry"])
    observations = [observe(traj.poses[k + 1], streams["sensor"]) for k in range(traj.n_steps)]
    size_x, size_y = world.size
    pf = ParticleFilter(MotionModel(cfg.motion), {variant: model}, cfg.filter, streams["filter"], angle_dim=2,
                        sampler=lambda n, rng, _obs: uniform_poses(n, rng, size_x, size_y))
    n = traj.n_steps
    err, yaw_err, var, ess, conv = (np.empty(n) for _ in range(5))
    conv = np.zeros(n, bool)
    elapsed = 0.0  # the steps only (predict, weight, resample, estimate), as RunResult says
    window = min(cfg.fit_window, n)
    fit_poses: list[np.ndarray] = []  # the estimates of the last `window` steps
    pf.initialize(initial_particles(cfg, traj.poses[0], cfg.filter.n_particles, streams["init"]))
    for k in range(n):
        t0 = time.perf_counter()
        res = pf.step(controls[k], traj.dt, {variant: observations[k]})
        elapsed += time.perf_counter() - t0
        if k >= n - window:
            fit_poses.append(res.estimate.mean.copy())
        truth = traj.poses[k + 1]
        err[k] = float(np.hypot(*(res.estimate.mean[:2] - truth[:2])))
        yaw_err[k] = abs((res.estimate.mean[2] - truth[2] + np.pi) % (2 * np.pi) - np.pi)
        p = pf.particles
        _, cov = weighted_stats(p.states, p.weights, 2)
        var[k] = cov[0, 0] + cov[1, 1]
        ess[k] = res.ess
        conv[k] = res.estimate.converged
    z, t0 = math.nan, time.perf_counter()
    if window:
        z = fit_z(model, belief or belief_observer(world, cfg, variant), fit_poses, observations[n - window:],
                  cfg.fit_samples, streams["fit"])
    inside = bool(res.estimate.contains(traj.poses[-1][:2]))
    return RunResult(variant, run, err, yaw_err, var, ess, conv, elapsed, z, not z < -cfg.fit_z_min, inside,
                     time.perf_counter() - t0)


# --------------------------------------------------------------------------- Monte Carlo
@dataclass
class MonteCarloResult:
    world: World
    runs: dict[str, list[RunResult]]

    def summary(self) -> dict:
        """Per variant: mean error over time (T,), its std, mean / median final error, mean time per run;
        with both variants, the speed ratio and the paired (by run) final-error difference with its standard error."""
        out: dict = {"n_runs": None, "n_steps": self.world.trajectory.n_steps, "n_objects": len(self.world.catalog),
                     "variants": {}}
        finals: dict[str, np.ndarray] = {}
        for v, rs in self.runs.items():
            e = np.stack([r.error for r in rs])
            var = np.stack([r.variance for r in rs])
            t = np.array([r.time_s for r in rs])
            fin = finals[v] = e[:, -1]
            out["n_runs"] = len(rs)
            out["variants"][v] = {
                "mean_final_error_m": float(fin.mean()),
                "median_final_error_m": float(np.median(fin)),
                "p90_final_error_m": float(np.quantile(fin, 0.9)),
                "mean_error_m": float(e.mean()),
                "mean_final_yaw_error_deg": float(np.degrees(np.mean([r.yaw_error[-1] for r in rs]))),
                # converged at the end: compact and through the fit test; compact alone; and converged with the
                # truth outside the final 95 % ellipse (a claim the truth contradicts)
                "final_converged_fraction": float(np.mean([r.final_converged for r in rs])),
                "final_compact_fraction": float(np.mean([r.converged[-1] for r in rs])),
                "false_convergence_fraction": float(np.mean([r.final_converged and not r.truth_in_ellipse for r in rs])),
                "truth_in_final_ellipse_fraction": float(np.mean([r.truth_in_ellipse for r in rs])),
                "mean_fit_time_per_run_s": float(np.mean([r.fit_time_s for r in rs])),
                "mean_time_per_run_s": float(t.mean()),
                "mean_time_per_step_ms": float(1e3 * t.mean() / e.shape[1]),
                "mean_final_variance_m2": float(var[:, -1].mean()),
                "error_over_time_mean_m": e.mean(0).tolist(),
                "error_over_time_std_m": e.std(0).tolist(),
                "variance_over_time_mean_m2": var.mean(0).tolist(),
            }
        if {"semantic", "geometric"} <= set(self.runs):
            vs = out["variants"]
            out["speed_ratio_semantic_over_geometric"] = vs["geometric"]["mean_time_per_run_s"] / vs["semantic"]["mean_time_per_run_s"]
            # paired by run (same trajectory, odometry, initial particles and filter seeds): is the gap in
            # final error larger than its Monte Carlo noise?
            d = finals["semantic"] - finals["geometric"]
            out["final_error_diff_m"] = float(d.mean())
            out["final_error_diff_se_m"] = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else None  # one run: no spread to measure
        return out


def _warm_up(cfg: AuvSimConfig) -> None:
    """Load what the first timed step would otherwise pay for (the motion model's cached JIT, the
    estimator's scikit-learn / scipy imports), so no variant's time holds one-off costs."""
    import scipy.spatial  # noqa: F401
    import sklearn.cluster  # noqa: F401

    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(0, 1, 64), rng.uniform(0, 1, 64), rng.uniform(-np.pi, np.pi, 64)])
    MotionModel(cfg.motion).propagate(states, Control(0.1, 0.0, 0.0), 1.0, rng)
    weighted_stats(states, np.full(64, 1 / 64), 2)


def run_monte_carlo(cfg: AuvSimConfig, progress: Optional[Callable[[], None]] = None, world: Optional[World] = None) -> MonteCarloResult:
    """``cfg.runs`` runs of every variant on the same world and seeds.

    The order of the variants alternates from run to run so that a slower or busier machine at any
    moment costs them alike. ``progress`` is called once per finished (run, variant).
    """
    cfg.validate()
    world = world or build_world(cfg)
    sensors = {v: make_sensor(world, cfg, v) for v in cfg.variants}
    beliefs = {v: belief_observer(world, cfg, v) for v in cfg.variants}
    _warm_up(cfg)
    runs: dict[str, list[RunResult]] = {v: [] for v in cfg.variants}
    for r in range(cfg.runs):
        order = cfg.variants if r % 2 == 0 else cfg.variants[::-1]
        for v in order:
            runs[v].append(simulate_run(world, cfg, v, r, sensors[v], beliefs[v]))
            if progress is not None:
                progress()
    return MonteCarloResult(world, runs)
