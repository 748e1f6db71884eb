# Friction sweep at paper scale (4000 discs, configs/paper.yaml): 3 friction coefficients x 3 seeds.
# About 1.5 minutes per variant per core (12 min 47 s for all 9 on one worker).  Run on a cluster:
#   python -m pipeline sweep configs/sweeps/paper-friction.yaml --scheduler tcp://host:8786 --results /shared/results
# Schema and sharing: pipeline/sweep.py. The variants of one seed share their (frictionless) packing.
name: paper-friction
base: ../paper.yaml
grid:
  contact.friction: [0.3, 0.5, 0.7]
  scene.seed: [1, 2, 3]
figure:
  x: contact.friction
  metrics: [biaxial.peak_stress_ratio, biaxial.critical_stress_ratio_mean]
