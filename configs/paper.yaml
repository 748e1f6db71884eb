# The paper's scene (Sec. 3): every stated value, and every open choice with a one-line reason.
# Units: SI. Field descriptions and ranges: pipeline/config.py. Measurements behind the choices: README.md.
scene:
  particles: 4000               # paper
  d50: 4.0e-3                   # open: makes the paper's dt 0.42 of the critical estimate (limit 0.5)
  d_min_ratio: 0.5              # paper
  d_max_ratio: 1.5              # paper
  uniformity_coefficient: 1.69  # paper
  grading_weighting: area       # open: d50 = number median, Cu from the mass (area) grading curve fits the paper best
  density: 2.0e3                # paper
  thickness: 1.0                # open: PFC2D convention, stresses in Pa for a 1 m slice
  seed: 1                       # open: any; the study varies it for the sample-to-sample spread
contact:
  kn: 2.5e8                     # paper
  kt_over_kn: 0.25              # paper
  friction: 0.5                 # paper (phi = 26.57 deg)
  normal_damping: 0.1           # open: a light contact dashpot removes elastic rattle, restitution 0.74 (the clipped dashpot; 0.73 unclipped)
  tangential_damping: 0.0       # open: sliding friction dissipates in shear; no second dashpot needed
  local_damping: 0.0            # open: none while loading, so the biaxial response is not damped artificially
integration:
  dt: 1.0e-6                    # paper
  max_dt_fraction: 0.5          # open: conservative Gershgorin estimate; refuse dt above half of it
  allow_unstable_dt: false
  allow_unstable_servo: false   # refuse a stage whose stress servo would ring (estimated loop gain above 1; study stability)
  skin_ratio: 0.07              # open: Verlet skin 7 % of d50: the fastest biaxial stage of 0.03-0.2 d50 (results do not depend on it)
  track_energy: true            # the energy balance is reported for the paper scene
packing:
  initial_solid_fraction: 0.45  # open: a random gas well below jamming, placed without overlap
  pressure: 2.5e5               # open: a twelfth of the confining stress: jammed, small overlaps
  local_damping: 0.7            # open: PFC's default for fast quasi-static compaction
  servo_gain: 5.0e-2
  max_strain_rate: 50.0         # open: fast compaction of the gas: 35 500 steps (5 s) at 4000 discs
  stress_tolerance: 0.02
  unbalanced_tolerance: 1.0e-2  # open: jammed is enough here; consolidation equilibrates to 1e-4 (e0 0.1540 vs 0.1516 at 1e-3)
  max_steps: 400000
  check_every: 500
  morton_numbering_min_particles: 8000  # open: numbered along a Morton curve the step is 1.06-1.08 x faster at 9000 discs, 1.13-1.9 x at 16000-256000, 0.95-1.10 x (noise) at 1000-4000 (bench --numbering); the paper's 4000 discs keep the placement's numbering
consolidation:
  confining_stress: 3.0e6       # open: with the friction below, e0 = 0.154 and mean overlap 1.02e-2 d50 (study consolidation)
  compaction_friction: 0.05     # open: near-frictionless compaction: e0 and overlap both within 0.004 and 2 % of the paper
  local_damping: 0.7            # open: equilibrium quickly; switched off for loading
  servo_gain: 2.0e-2
  max_strain_rate: 5.0
  stress_tolerance: 0.005
  unbalanced_tolerance: 1.0e-4
  kinetic_tolerance: 1.0e-6
  max_steps: 600000
  check_every: 1000
biaxial:
  inertial_number: 2.0e-4       # open: errors far below the seed spread, sigma11 held to 0.2 % (1.0 % at I = 1e-3, 0.4 % at 4e-4: a factor 2 margin); study accuracy
  final_axial_strain: 0.25      # open: well into the critical state
  servo_gain: 0.1               # open: sigma11 RMS deviation 0.21 % (first 6 %: 0.02: 0.95 %; 0.05: 0.39 %), peak unchanged
  max_strain_rate_factor: 10.0
  local_damping: 0.0
  record_every_strain: 5.0e-4
  snapshot_every_strain: 0.005  # open: pairs every 0.5 % strain; the slip stages take the nearest pair
  snapshot_increment: 2.0e-4    # open: 0.02 % strain: small against the stages, large against round-off
  critical_state_fraction: 0.6  # open: critical state averaged over the last 40 % of the strain
  energy_closure_tolerance: 0.01  # open: the accuracy goal; the paper run closes to 1.7e-4
voidcells:
  min_overlap: 0.0
slip:
  beta_deg: 45.0                # paper
  initial_loading_fraction: 0.4 # open: (a) where the deviator first reaches 40 % of its peak
  softening_fraction: 0.5       # open: (c) halfway from peak to critical state, after the peak
  strains: null
  band_pixel: 0.5              # open: two pixels per mean void cell resolve the bands
  band_null_samples: 99         # open: p down to 0.01 against isotropic spectra of the same radial profile
  band_clip_quantile: 0.98      # open: unclipped, the most extreme cells move 12 of the paper run's 100 band angles by more than their uncertainty, 0.95 - 0.995 instead of 0.98 only 2 - 3 (study band_clipping)
figures:
  dpi: 150
  formats: [png, pdf]
execution:
  checkpoint_every_steps: 20000 # a checkpoint every few seconds of a paper-scale run; no effect on results
