"""swapf's synthetic world: cities, flights, rendering, noise, training sets, the Dubai converter.

In-memory API (what the localizer's tests and benchmarks use)::

    from pipelines.synth import make_city, make_flight, render_flight, load_dubai_tile8, Camera

    city = make_city(1500, 2000, mpp=1.0, seed=0)        # City: .map (SemanticMap, WORLD_CLASSES),
                                                          #   .heights (H, W) uint8 m, .rgb, .vehicles
    cam = Camera(512, 512, 60.0)
    gt, tel = make_flight(city.map, 200, seed=0, altitude=200.0, camera=cam)   # or altitude=(150, 500)
    labels = render_flight(city.map, cam, gt, heights=city.heights, vehicles=city.vehicles,
                           noise="medium", rng=np.random.default_rng(0))      # (T, H, W) uint8 UAV ids
    labels, frames = render_flight(city.map, cam, gt, heights=city.heights, rgb=city.rgb)  # + (T, H, W, 3)
    dubai_map, dubai_rgb = load_dubai_tile8()             # vendored tile 8 part 3, 1.0 m/px

- ``make_city(height, width, mpp=1.0, seed=0, rgb=True, vehicle_density=1.0) -> City``
- ``make_flight(world_map, n_frames, seed=0, altitude=200.0, fps=1.0, speed=12.0, yaw_mode='track',
  camera=None, telemetry_noise='medium', with_alt=True, with_compass=False) -> (Trajectory, Telemetry)``
  Telemetry row k describes the motion from frame k to frame k+1 (see :mod:`pipelines.synth.flight`).
- ``render_flight(world_map, camera, gt, heights=None, noise=None, rng=None, rgb=None, vehicles=None)``
  -> labels (T, H, W) uint8, or (labels, rgb_frames (T, H, W, 3) uint8) when ``rgb`` is given.
- ``Renderer(world_map, camera, heights, rgb, vehicles).render(pose, with_rgb, rng) -> (labels, rgb)``
  for one frame at a time; ``frame_affine``/``map_points_to_frame`` give the exact geometry.
- ``SegNoise`` (presets none/light/medium/strong) and ``change_map`` (buildings added/removed).
- ``load_dubai_tile8(mpp=1.0, water='keep') -> (SemanticMap, rgb)``, ``convert_dubai(image, mask, ...)``.
- ``write_flight(out_dir, ...)``, ``write_uav_dataset``, ``write_sat_dataset``, ``contact_sheet``.

Everything stochastic takes a seed or a ``numpy.random.Generator``; the same seed gives identical
outputs.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from localize.formats import Camera, SemanticMap, Trajectory
from pipelines.synth.city import City, make_city
from pipelines.synth.dubai import building_heights, convert_dubai, load_dubai_tile8
from pipelines.synth.flight import TelemetryNoise, make_flight, make_track, telemetry_from_gt
from pipelines.synth.noise import SegNoise, as_seg_noise, change_map
from pipelines.synth.render import Renderer, frame_affine, map_points_to_frame, render_frame
from pipelines.synth.vehicles import place_vehicles
from pipelines.synth.writer import write_flight
from pipelines.synth.datasets import write_sat_dataset, write_uav_dataset
from pipelines.synth.contact import contact_sheet, contact_sheet_from_flight


def render_flight(world_map: SemanticMap, camera: Camera, gt: Trajectory, heights: Optional[np.ndarray] = None,
                  noise=None, rng: Optional[np.random.Generator] = None, rgb: Optional[np.ndarray] = None,
                  vehicles: Optional[np.ndarray] = None, progress: bool = False):
    """Render every gt pose of a flight.

    Parameters
    ----------
    world_map, camera, gt : the world, the camera, the poses (x, y, alt, yaw per frame)
    heights : optional (H, W) building heights (m) for roofs displaced by perspective and walls
    noise : None, a SegNoise or a preset name ('light', 'medium', 'strong') applied to the labels
    rng : numpy Generator for the label noise (default: default_rng(0)); the RGB sensor noise draws from a
        child stream spawned from it, so the labels are the same with or without ``rgb``
    rgb : optional (H, W, 3) RGB map: also return RGB frames
    vehicles : optional (N, 5) vehicle table (see ``place_vehicles``)

    Returns
    -------
    labels (T, H, W) uint8 UAV class ids; or (labels, rgb_frames (T, H, W, 3) uint8) if ``rgb`` is given
    """
    seg = as_seg_noise(noise)
    rng = np.random.default_rng(0) if rng is None else rng
    rgb_rng = rng.spawn(1)[0] if rgb is not None else None  # its own stream: drawing it leaves rng untouched
    r = Renderer(world_map, camera, heights, rgb, vehicles)
    T = len(gt)
    labels = np.empty((T, camera.height, camera.width), np.uint8)
    frames = np.empty((T, camera.height, camera.width, 3), np.uint8) if rgb is not None else None
    poses = gt.poses
    it = range(T)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="render", unit="frame")
    for k in it:
        lab, img = r.render(poses[k], with_rgb=rgb is not None, rng=rgb_rng)
        labels[k] = seg.apply(lab, rng) if seg is not None else lab
        if frames is not None:
            frames[k] = img
    return labels if frames is None else (labels, frames)


__all__ = [
    "Camera", "City", "Renderer", "SegNoise", "TelemetryNoise", "building_heights", "change_map", "convert_dubai",
    "frame_affine", "load_dubai_tile8", "make_city", "make_flight", "make_track", "map_points_to_frame",
    "place_vehicles", "render_flight", "render_frame", "telemetry_from_gt", "write_flight", "write_sat_dataset",
    "write_uav_dataset", "contact_sheet", "contact_sheet_from_flight",
]
