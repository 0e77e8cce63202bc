# The published SWA-PF settings at fixed altitude (Yuan et al. 2025 and its code): 5,000 particles whose
# number decays N <- max(1000, 0.8 N), multinomial resampling every frame, weight = const / E^2 with the
# code's edge-weighted "bowl" matrix, 100 yaw bins of 3.6 deg, distance maps capped at 100 px,
# semantic-aligned initialization from the frame's central class, no recovery.
# The class mapping is left at the defaults (as in our configs: water used where the map has it, vehicle
# read as road; the published code scores other, building, road and vegetation only), so a comparison
# with ours isolates the filter and the likelihood. Other differences from the published code: E sums
# K = 1024 sampled pixels, not every pixel of a 400 x 400 resized frame, and its constant (1) is not
# rescaled to that; a sample off the map costs the cap (the code adds 100000 x the distance off the map,
# and gives no weight to a particle whose centre is off it); the population first decays on the second
# frame (the first keeps N after its resampling).
filter:
  n_particles: 5000
  population: decay
  n_min: 1000
  decay: 0.8
  ess_threshold: 1.0           # the published code resamples every step
  resampler: multinomial       # its remap: sorted uniform draws on the cumulative weights
  tempering_ess: 0.0
  recovery: false
sensor:
  likelihood: published
  distance_cap_px: 100
  yaw_bins: 100
observation:
  stratify_power: 1.0          # per-pixel cost over all classes, as the published code
  center_field: bowl           # its weight matrix: 1 + the distance from the centre (edges weigh most)
init:
  mode: central
  oversample: 1
convergence:
  enabled: false               # the published code reports no convergence test
