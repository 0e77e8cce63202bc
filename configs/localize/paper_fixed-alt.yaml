# The published SWA-PF settings at fixed altitude (Yuan et al. 2025 and its code): 5,000 particles whose
# number decays N <- max(1000, 0.8 N), weight = const / E^2, 100 yaw bins of 3.6 deg, distance maps capped
# at 100 px, semantic-aligned initialization from the frame's central class, no recovery.
# The class mapping is left at the defaults (as in our configs: water used where the map has it), so a
# comparison with ours isolates the filter and the likelihood.
filter:
  n_particles: 5000
  population: decay
  n_min: 1000
  decay: 0.8
  ess_threshold: 1.0           # the published code resamples every step
  tempering_ess: 0.0
  recovery: false
sensor:
  likelihood: published
  distance_cap_px: 100
  yaw_bins: 100
observation:
  stratify_power: 1.0          # per-pixel cost over all classes, as the published code
init:
  mode: central
  oversample: 1
convergence:
  enabled: false               # the published code reports no convergence test
