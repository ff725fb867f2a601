# Parameters of the controller node (robust_adaptive_control.nodes.controller_node).
# Read-only keys are fixed when the node starts; the others change at run time with
# `ros2 param set /controller <name> <value>` and act from the next control step (estimates kept).
# Doubles are written with a decimal point (an integer is refused for a double parameter).
/**:
  ros__parameters:
    # Control law: cartesian, mrac, pd or failover (read-only).
    law: cartesian
    # Plant model: arm or joint; empty derives it from the law (cartesian: arm, mrac: joint;
    # pd needs it) (read-only).
    model: ''
    # Control period (s), 1e-6 .. 1.0 (read-only).
    dt: 0.001
    # Wall time without joint_states after which zero effort is published (s), 0.001 .. 3600.
    state_timeout: 0.5
    # Wall time a state waits for a covering reference before the nearest point is held (s).
    reference_timeout: 1.0
    # Arm laws: singularity threshold on |det(Dhat_a Dhat_a^T)| (SI units of D_a D_a^T), > 0.
    eps_d: 0.01
    # Arm laws: torque clip while the singularity guard is on (N m), > 0.
    singular_torque_limit: 10.0

    arm:
      # Joint names expected in joint_states, in joint order (read-only).
      joint_names: [joint1, joint2, joint3]
      # Saturation per actuated joint, in joint order (N m), each > 0.
      torque_limit: [50.0, 50.0]
      # Nominal (controller-side) arm data of theory 4.1 (read-only).
      link_lengths: [0.5, 0.5, 0.5]                              # m
      com: [0.25, 0.25, 0.25]                                    # m, joint i to centre of mass
      masses: [1.2, 0.64, 0.6]                                   # kg
      inertias: [0.016666666666666666, 0.02, 0.008333333333333333]  # kg m^2, about the COM
      # Passive (unactuated) joints: a bool mask, or 1-based joint numbers like [3] (read-only).
      passive_joints: [false, false, true]

    joint:
      # The joint name expected in joint_states (read-only).
      joint_name: joint1
      # Saturation |u| <= limit (N m), one value > 0.
      torque_limit: [10.0]

    cartesian:
      lambda: [10.0, 10.0]      # 1/s, Lambda per axis x, y (also the arm pd)
      k: [10.0, 10.0]           # 1/s, K per axis x, y (also the arm pd)
      gamma: [2.0, 2.0, 2.0, 2.0, 2.0]  # adaptation gains of the 5 bound estimates
      sigma: 0.05               # sigma-modification, > 0
      eps: 0.05                 # m/s^2, chattering constant, > 0
      robust: true              # false: dv = 0 and theta_hat frozen
      theta_hat0: [0.0, 0.0, 0.0, 0.0, 0.0]  # initial estimates, >= 0 (read-only)

    mrac:
      a0: 50.0                  # 1/s^2, reference-model stiffness (also the joint pd)
      a1: 30.0                  # 1/s, reference-model damping (also the joint pd)
      b: 150.0                  # 1/s^2, reference-model input gain (also the joint pd)
      q: [40.0, 40.0]           # diagonal (q11, q22) of the Lyapunov weight Q
      gamma: [1.5, 1.5, 1.5]    # adaptation gains gamma0..2
      f_max: 3.0                # N m, robust-term amplitude F_max, >= 0, <= joint.torque_limit
      phi: 0.3                  # rad/s, boundary layer Phi (0: sgn)
      k0: [0.0, 0.0, 0.0]       # initial gains k(0) (N m/rad, N m/rad, N m s/rad) (read-only)
      adaptation: true          # false holds the gains k
      robust: true              # false: v = 0

    failover:                 # law failover: actuator failures (all read-only but brake_gain)
      detect_from_effort: true  # declare failures from command vs applied effort (joint_states)
      use_status: true          # take failed_joints of simulator/status as a notification
      detector:
        threshold: 0.02         # N m, mismatch when |c - a| > threshold + relative |c|
        relative: 0.05          # -, in [0, 1)
        min_effort: 0.05        # N m, a sample counts only when |c| > min_effort
        confirm_steps: 3        # consecutive mismatches that declare a failure
        history: 50             # recent commands an applied effort is matched against
      policy: stop              # stop | shrink: brake when the point is unsafe; continue: never
      brake_gain: 0.1           # N m s/rad, tau = -brake_gain q' while braking

    pd:
      kp: 5.0                   # N m/rad, joint pd proportional gain, >= 0
      kd: 0.6                   # N m s/rad, joint pd derivative gain, >= 0

    # Late states (realtime): docs/controller.md, "Late states".
    late:
      age: 0.003                # s, older (beyond the fastest recent delivery): adaptation frozen
      missed: 3                 # a state after this many missed steps is late too
      stale_age: 0.02           # s, read after missed steps and older: never answered
      stall_gap: 0.05           # s of simulation time since the last answer: a stall, rejoin
      rejoin_time: 1.5          # s, blend from the present state back to the reference
      rejoin_plan: true         # shape the arm's blend for its free link (read-only)
      torque_rate: 200.0        # N m/s, torque rate limit while rejoining (from 0 at the resume)
      wall_clock: true          # judge ages against the wall clock (false for a lockstep simulator)

    realtime_priority: 0        # SCHED_FIFO priority of every thread, 0 = normal (read-only)
    cpu_affinity: ''            # CPUs of every thread, e.g. '1'; '' keeps them (read-only)
