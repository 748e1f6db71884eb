# A small scene that runs the whole pipeline in well under a minute (tests and CI).
extends: paper.yaml
scene:
  particles: 300
consolidation:
  max_steps: 200000
biaxial:
  inertial_number: 1.0e-3
  final_axial_strain: 0.06
  record_every_strain: 1.0e-3
  snapshot_every_strain: 0.01
  snapshot_increment: 5.0e-4
figures:
  dpi: 80
