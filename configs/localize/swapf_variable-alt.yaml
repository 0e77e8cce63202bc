# SWA-PF, our settings for variable altitude with the altitude unknown (searched over 100-600 m; the
# accuracy benchmark flies 150-500 m): 40,000 particles.
filter:
  n_particles: 40000
motion:
  alt_min: 100.0
  alt_max: 600.0
init:
  alt_layers: 8
