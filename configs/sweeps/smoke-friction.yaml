# Friction sweep of the smoke scene (300 discs): 3 friction coefficients x 2 seeds = 6 variants.
# Run: python -m pipeline sweep configs/sweeps/smoke-friction.yaml [--workers N | --scheduler tcp://host:8786]
# Schema and sharing: pipeline/sweep.py. The variants of one seed share their (frictionless) packing.
name: smoke-friction
base: ../smoke.yaml
grid:
  contact.friction: [0.3, 0.5, 0.7]
  scene.seed: [1, 2]
figure:
  x: contact.friction
  metrics: [biaxial.peak_stress_ratio, biaxial.critical_stress_ratio_mean]
