# Parameters of the trajectory node (robust_adaptive_control.nodes.trajectory_node).
# (ro) = read-only, fixed at start; the others can change at run time (ros2 param set): a circle
# change is checked against the nonsingular region and blended in, or refused with the reason.
# Doubles are written with a decimal point (an integer is refused for a double parameter).
/**:
  ros__parameters:
    mode: circle                 # (ro) circle (tip x, y; m) | sine (MRAC input r; rad)
    circle:
      center: [0.0, 0.0]         # m, (x, y) in the arm base frame
      radius: 0.2                # m, > 0
      period: 5.0                # s per lap, > 0 (rest-to-rest quintic timing)
      phase: 0.0                 # rad, start angle at the centre
      laps: 1                    # -, >= 1 (integer)
      max_speed: 0.8             # m/s, largest peak tip speed; a faster circle is refused
      max_acceleration: 3.5      # m/s^2, largest peak tip acceleration
    start_delay: 1.0             # (ro) s after the node start when start_time < 0
    start_time: -1.0             # (ro) s on the node clock (sim time); < 0: now + start_delay
    sine:
      amplitude: 1.0             # rad, A of r = A sin(omega t)
      omega: 0.15707963267948966 # rad/s, > 0 (0.05 pi, theory 4.2)
      max_rate: 4.0              # rad/s, largest peak rate |A| omega; a faster sine is refused
      max_acceleration: 16.0     # rad/s^2, largest peak acceleration |A| omega^2
    eps_d: 0.01                  # (ro) SI units of D_a D_a^T, singularity threshold
    arm:                         # (ro) the planner's nominal arm (theory 4.1, pattern 'default')
      link_lengths: [0.5, 0.5, 0.5]                                  # m
      com: [0.25, 0.25, 0.25]                                        # m
      masses: [1.2, 0.64, 0.6]                                       # kg
      inertias: [0.016666666666666666, 0.02, 0.008333333333333333]   # kg m^2
      passive_joints: [false, false, true]                           # - (by design)
      joint_names: [joint1, joint2, joint3]                          # - names in failed_joints
    sample_period: 0.01          # (ro) s between reference samples
    horizon: 1.0                 # (ro) s covered by each window
    publish_rate: 20.0           # (ro) Hz, windows per second on the node clock
    blend_time: 0.5              # s, transition after an accepted change, > 0
    failover:                    # (formerly failure_policy, failure_blend_time, failure_margin)
      policy: stop               # stop | shrink | continue: remaining circle unsafe after a failure
      blend_time: 0.5            # s, stop or shrink transition after a failure, > 0
      margin: 0.01               # m, clearance of a shrunk circle from the semi-singular region
    prefetch_failure_maps: true  # (ro) load the maps of the splits one failure away at start
    frame_id: base_link          # (ro) frame of reference and ~/path markers
    exit_when_done: false        # (ro) exit when the reference has ended (+ settle_time)
    duration: 0.0                # (ro) s of reference for exit_when_done; 0: laps * period / 150 s (sine)
    settle_time: 0.5             # (ro) s after the end before exit_when_done exits
