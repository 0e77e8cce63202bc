# Defaults of `swapf auv-sim` (identical to the built-in ones). Units: metres, seconds, degrees where the key
# says _deg. Every key of the core's filter config (localize/filter.py FilterConfig) may be set under
# `filter:`; the ones not listed take the core's defaults (not its altitude keys: the AUV is planar). `objects:` is
# what the likelihood believes of the detector, `detector:` what is simulated: a different field of view or
# range window between them is warned about (a deliberate mismatch is a robustness experiment).
runs: 100
seed: 0
variants:
- semantic
- geometric
# an object catalog CSV instead of the generated arena (class,x,y,heading,length,width: auv-sim's catalog.csv)
catalog: null
init: gaussian
init_sigma_xy: 1.5
init_sigma_yaw_deg: 10.0
arena:
  size_x: 50.0
  size_y: 50.0
  n_objects: 40
  class_weights:
  - 0.25
  - 0.25
  - 0.2
  - 0.15
  - 0.15
  pipe_length:
  - 3.0
  - 7.0
  pillar_diameter:
  - 0.4
  - 1.0
  box_length:
  - 1.5
  - 3.0
  box_width:
  - 1.0
  - 2.0
  tank_diameter:
  - 2.0
  - 3.5
  wreck_length:
  - 4.0
  - 7.0
  wreck_width:
  - 1.5
  - 2.5
  gap: 1.5
  margin: 1.0
  path_clearance: 2.0
  max_tries: 2000
  position_tries: 200
trajectory:
  kind: lawnmower
  margin: 6.0
  lane_spacing: 12.0
  speed: 1.25
  dt: 1.0
  heading_gain: 1.0
  max_yaw_rate_deg: 30.0
  accept_radius: 1.5
  max_steps: 400
odometry:
  sigma_v: 0.03
  sigma_yaw_rate_deg: 0.3
detector:
  fov_deg: 120.0
  min_range: 0.5
  max_range: 15.0
  p_detect: 0.9
  p_correct_class: 0.85
  sigma_range: 0.1
  sigma_bearing_deg: 1.0
  clutter_rate: 0.1
  occlusion: false
objects:
  fov_deg: 120.0
  min_range: 0.5
  max_range: 15.0
  p_detect: 0.9
  p_correct_class: 0.85
  sigma_range: 0.15
  sigma_bearing_deg: 1.5
  gate_sigma: 4.0
  clutter_rate: 0.1
  soft_range: 0.2
  soft_bearing_deg: 1.0
  temperature: 1.0
scanner:
  n_beams: 48
  fov_deg: 120.0
  max_range: 15.0
  sigma_range: 0.1
  p_random: 0.02
  p_dropout: 0.02
scan:
  sigma_range: 0.15
  w_hit: 0.9
  w_random: 0.05
  w_max: 0.05
  max_tolerance: 1.0e-06
  temperature: 1.0
  chunk: 1048576
motion:
  sigma_v: 0.035
  sigma_v_frac: 0.02
  sigma_yaw_rate: 0.01
  sigma_xy_walk: 0.01
  sigma_yaw_walk: 0.005
filter:
  n_particles: 500
  recovery: false
  estimator:
    eps_m: 1.0
    min_samples: 5
    subsample: 400
    compact_m: 3.0
    converge_spread_m: 0.5
    converge_weight: 0.7
    cov_floor_m: 0.02
# the end-of-run fit test: converged at the end = a compact estimate whose last fit_window observations are as
# likely there as the likelihood's own sensor model expects (z >= -fit_z_min); fit_window 0: compactness alone
fit_window: 20
fit_samples: 40
fit_z_min: 3.0
