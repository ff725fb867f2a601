# Parameters of the viewer node (robust_adaptive_control.nodes.viewer_node): the run live in
# Foxglove over a Foxglove WebSocket (docs/viewing.md). (ro) = read-only, fixed at start.
# Give it the arm.* values of the simulator when the arm is not the default one.
/**:
  ros__parameters:
    model: arm                   # (ro) arm | joint: the plant drawn
    host: 127.0.0.1              # (ro) address to bind; 0.0.0.0 serves every interface
    port: 8765                   # (ro) TCP port, 0 .. 65535; 0 picks a free one (logged)
    rate: 30.0                   # Hz, 1 .. 120: frames per second (the newest state, sampled)
    trace_time: 3.0              # s of tip trace behind the tip, 0.1 .. 600
    arm:
      link_lengths: [0.5, 0.5, 0.5]                  # (ro) m
      com: [0.25, 0.25, 0.25]                        # (ro) m
      masses: [1.0, 0.8, 0.5]                        # (ro) kg (not drawn; checked with the arm)
      inertias: [0.020833333333333332, 0.016666666666666666, 0.010416666666666666]  # (ro) kg m^2
      passive_joints: [false, false, true]           # (ro) mask or 1-based joint numbers
      joint_names: [joint1, joint2, joint3]          # (ro) names in joint_states
    joint:
      joint_name: joint1         # (ro) model joint: its name in joint_states
