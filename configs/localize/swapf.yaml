# SWA-PF, our settings (the built-in defaults written out): fixed or variable altitude, with or without
# an alt column, any map in the swapf formats. Every key is optional; unknown keys are errors.
filter:
  n_particles: 5000
  resampler: systematic        # systematic | stratified | residual | multinomial
  ess_threshold: 0.5
  tempering_ess: 0.3           # adaptive tempering: no collapse on one frame
  population: fixed            # fixed | decay | kld
  recovery: false              # AMCL's alpha_slow/alpha_fast injection; the look-alike test below replaces it
  inject_weight: 0.01          # prior weight of injected / reseeded particles (Mixture-MCL)
motion:
  sigma_v: 0.4
  sigma_v_frac: 0.03
  sigma_yaw_rate: 0.01
  sigma_xy_walk: 0.3
  alt_min: 100.0               # altitude range when the telemetry has no alt
  alt_max: 600.0
sensor:
  likelihood: gaussian         # gaussian (ours) | published (const / E^2)
  distance_cap_px: 100
  sigma_m: 6.0
  sigma_max_m: 30.0
  floor: 4.0
  temperature: 40.0
  kernel: numba                # numba | numpy
  reverse_weight: 0.0          # > 0 adds the map -> frame term (faster convergence on an up-to-date map,
                               # less robust to map changes: benchmarks/results/swapf_accuracy.md)
  yaw_bins: 0                  # 100 = the paper's 3.6 deg bins
observation:
  n_samples: 1024
  stratify: true
  stratify_power: 0.5
  center_field: center         # ours: the centre counts most (the published code's 'bowl': the edges)
  center_edge_weight: 0.5
  class_alpha: {}              # per map class coefficient of its samples (default 1; not normalized away)
  class_reliability: {}        # per map class: how often a frame pixel of it is right (the UAV segmenter's
                               # precision), a coefficient through a right/wrong mixture; or instead:
  confusion: null              # the UAV segmenter's confusion.csv (a seg checkpoint's), precision from it;
                               # `swapf run` sets it from its checkpoint (segment.class_reliability)
  confusion_prior: map         # that precision for the map's class shares (the flight's area) | validation
init:
  mode: rings                  # rings | central (the paper's) | uniform
  oversample: 4
  top_fraction: 0.01
  focus: 0.5                   # this share of the ring-matched positions among the best 3 % of those cells
  focus_fraction: 0.03
  start_xy_m: null             # a start prior, e.g. the last GNSS fix: [x, y] map metres (or start_lonlat: [lon, lat]);
  start_sigma_m: 30.0          # null = the whole map (swapf localize --start / --start-lonlat / --start-sigma)
convergence:
  enabled: true
  evidence_min_nats: 6.0
  lost_nats: 20.0
  reseed_on_fit_drop: true     # sensor resetting also while a confirmed estimate's own fit has collapsed (kidnapping)
  consistency_frames: 10       # std_xy / the ellipse also hold how far the estimate moved against the odometry
                               # over its last 10 compact frames (0 = off; the poses are the same either way)
search:                        # exhaustive track search: every 6 m cell x 48 headings of the map, scored along
  enabled: false               # its dead-reckoned track (needs an alt column; gaussian likelihood)
  cell_m: 6.0
  yaw_bins: 48
  max_memory_gib: 4.0          # the grid's peak memory (about 5 x 4 bytes per hypothesis): more is an error
  sigma_m: 10.0
  every: 2                     # score every 2nd frame
  every_confirmed: 6           # ... every 6th while the estimate is confirmed
  window_frames: 12            # re-anchor every 12 frames, keeping the evidence
  min_frames: 3
  margin_nats: 10.0            # best track over every track ending > convergence.probe_exclusion_m away
  agree_m: 15.0                # an estimate this close to the best track is confirmed when the
  confirm_evidence_nats: 0.0   # look-alike evidence (convergence) is at least this
  evidence_cap_nats: 300.0
  drift_nats: 1.0
  inject_fraction: 0.5         # an estimate > probe_exclusion_m from the best track: this share of the
  inject_weight: 0.5           # particles redrawn around it, when its margin is clear or when the
  lead_nats: 20.0              # estimate's own track trails it by this, before a first confirmation
                               # (null: only a clear margin)
  replaces_reseed: true
  veto: true                   # a new confirmation needs the best track on the estimate, leading by
  veto_margin_nats: 10.0       # this (10: the search alone confirms); a confirmed estimate loses it when
                               # the best track ends > probe_exclusion_m away, leading by margin_nats
mapping:                       # UAV class -> map class (null = not used)
  roof: building
  wall: building
  ground: ground
  road: road
  vegetation: vegetation
  water: auto                 # the map's water class if it has one, else not used
  vehicle: road
