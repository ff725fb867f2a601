# The space-manipulator joint with the robust MRAC over +-30 % of every plant coefficient
# (stiffness, damping, input gain, viscous and Coulomb friction, each drawn on its own), a
# disturbance of up to 0.2 N m with a seed per run, and an initial angle error of up to
# +-0.2 rad. The whole 150 s of theory 4.2 per run.
name: joint_mismatch
scenario: mrac_default
sampling: monte_carlo
runs: 1000
seed: 1
chunk_size: 50
objective: error_rms_after_20s
parameters:
  alpha0: {range: [0.7, 1.3]}
  alpha1: {range: [0.7, 1.3]}
  beta: {range: [0.7, 1.3]}
  f_v: {range: [0.7, 1.3]}
  f_c: {range: [0.7, 1.3]}
  d_max: {range: [0.0, 0.2]}
  seed: {integers: [0, 99999]}
  th0: {range: [-0.2, 0.2]}
heatmap: [beta, f_c]
