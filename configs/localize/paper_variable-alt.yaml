# The published SWA-PF settings at variable altitude: as paper_fixed-alt.yaml with 40,000 particles.
# The class mapping is left at the defaults (as in our configs: water used where the map has it), so a
# comparison with ours isolates the filter and the likelihood.
filter:
  n_particles: 40000
  population: decay
  n_min: 1000
  decay: 0.8
  ess_threshold: 1.0
  resampler: multinomial
  tempering_ess: 0.0
  recovery: false
sensor:
  likelihood: published
  yaw_bins: 100
observation:
  stratify_power: 1.0
  center_field: bowl
init:
  mode: central
  oversample: 1
convergence:
  enabled: false
