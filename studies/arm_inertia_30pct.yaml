# The arm with the Cartesian law over +-30 % mismatch of every inertial parameter of the real
# arm (masses, centres of mass and inertias of the three links, each drawn on its own), the
# nominal model fixed at the data of theory 4.1 (its centres of mass at the real arm's default
# ones), with the disturbance of the robustness runs (d_max = 0.1 N m, a
# new seed per run). docs/studies.md shows its results.
name: arm_inertia_30pct
scenario: arm_default
sampling: monte_carlo
runs: 1000
seed: 1
chunk_size: 50
objective: error_rms_after_2s
parameters:
  mass_1: {range: [0.7, 1.3]}
  mass_2: {range: [0.7, 1.3]}
  mass_3: {range: [0.7, 1.3]}
  com_1: {range: [0.7, 1.3]}
  com_2: {range: [0.7, 1.3]}
  com_3: {range: [0.7, 1.3]}
  inertia_1: {range: [0.7, 1.3]}
  inertia_2: {range: [0.7, 1.3]}
  inertia_3: {range: [0.7, 1.3]}
  seed: {integers: [0, 99999]}
fixed:
  d_max: 0.1
heatmap: [mass_3, inertia_3]
tune:
  trials: 30
  statistic: max
  torque_limit: 50.0
  seed: 0
  parameters:
    lam_x: {range: [5.0, 20.0]}
    lam_y: {range: [5.0, 20.0]}
    k_x: {range: [5.0, 20.0]}
    k_y: {range: [5.0, 20.0]}
    gamma: {range: [0.2, 4.0]}   # all five adaptation gains
    sigma: {range: [0.01, 0.5]}
