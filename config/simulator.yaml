# Parameters of the simulator node (robust_adaptive_control.nodes.simulator_node), with their
# defaults (docs/reproduction.md). docs/simulator.md has the full table.
# Read-only keys are fixed when the node starts; the others can be set at run time
# (initial state and disturbance take effect at the next ~/reset, command_timeout and
# busy_wait at once).
/**:
  ros__parameters:
    # Plant model: arm (planar arm with passive joints) or joint (space joint). Read-only.
    model: arm
    # Schedule: realtime (wall-clock deadlines) or lockstep (one step per command). Read-only.
    mode: realtime
    # Simulation rate (Hz), 1.0 .. 10000.0; dt = 1 / rate. Read-only.
    rate: 1000.0

    # --- arm (model: arm), Shin & Lee; read-only except the initial state ---
    # Link lengths l_i (m), > 0; their number is the number of joints.
    arm.link_lengths: [0.5, 0.5, 0.5]
    # Joint i to centre of mass of link i, along the link (m), in [0, l_i].
    arm.com: [0.25, 0.25, 0.25]
    # Link masses m_i (kg), > 0.
    arm.masses: [1.0, 0.8, 0.5]
    # Link inertias about the centre of mass I_i = m_i l_i^2 / 12 (kg m^2), > 0.
    arm.inertias: [0.020833333333333332, 0.016666666666666666, 0.010416666666666666]
    # Passive (free-swinging) joints: a bool mask, or 1-based joint numbers such as [3].
    arm.passive_joints: [false, false, true]
    # Viscous joint friction (N m s/rad), >= 0.
    arm.friction: [0.0, 0.0, 0.0]
    # JointState names, one per joint.
    arm.joint_names: [joint1, joint2, joint3]
    # Actuator effort limits (N m), > 0: commands are clamped to +-limit (counted, warned).
    arm.effort_limits: [50.0, 50.0, 50.0]
    # Joint-rate limits (rad/s), > 0: a faster joint is a runaway: the plant stops (fault).
    arm.velocity_limits: [50.0, 50.0, 50.0]
    # Initial joint angles (rad), within +-2 pi: the paper run's start, IK of
    # p0 = (0.25, -0.05) m, q3 = pi/2.
    arm.initial_positions: [-2.580140987918031, 2.105483561205754, 1.5707963267948966]
    # Initial joint rates (rad/s), within arm.velocity_limits.
    arm.initial_velocities: [0.0, 0.0, 0.0]

    # --- joint (model: joint), Liu et al.; read-only except the initial state ---
    # Elastic coefficient per unit inertia (1/s^2), >= 0.
    joint.alpha0: 0.5
    # Viscous coefficient per unit inertia (1/s), >= 0.
    joint.alpha1: 0.7
    # Input gain, 1/inertia (1/(kg m^2)), > 0.
    joint.beta: 70.0
    # Viscous friction f_v (N m s/rad), >= 0.
    joint.f_v: 1.6
    # Coulomb friction f_c (N m), >= 0.
    joint.f_c: 0.5
    # JointState name of the joint.
    joint.joint_name: joint1
    # Actuator effort limit (N m), > 0: commands are clamped to +-limit.
    joint.effort_limit: 10.0
    # Joint-rate limit (rad/s), > 0: beyond it the state is a runaway (fault).
    joint.velocity_limit: 50.0
    # Initial angle (rad), within +-2 pi.
    joint.initial_position: 0.0
    # Initial rate (rad/s), within joint.velocity_limit.
    joint.initial_velocity: 0.0

    # --- disturbance of the paper runs (piecewise constant, new sample every 0.01 s) ---
    # Add the random joint disturbance.
    disturbance.enabled: false
    # Bound per joint (N m), 0.0 .. 1000.0 (spec: 0.1 for the arm, 0.2 for the joint).
    disturbance.d_max: 0.1
    # Seed of numpy.random.default_rng, 0 .. 2147483647.
    disturbance.seed: 0

    # Realtime: a command is held at most this long after the state it answers, then
    # timeout_policy acts (s), 0.001 .. 3600.0.
    command_timeout: 0.02
    # Realtime, after command_timeout: brake (damping -timeout_brake_gain q' on the actuated
    # joints) or zero (no torque, the arm coasts).
    timeout_policy: brake
    # Damping of the timeout brake (N m s/rad), > 0.
    timeout_brake_gain: 2.0
    # Realtime: polled (not slept) part of each period (s), 0.0 .. 1.0; 0.001 = never sleep.
    busy_wait: 0.001
    # Realtime: CPUs of every thread of the process, e.g. '1' or '0,1'; '' keeps the CPU set.
    cpu_affinity: ''
    # Realtime: SCHED_FIFO priority of the loop, 0 .. 99 (0: normal scheduler; needs root or an
    # rtprio limit). With a priority, set busy_wait to about 0.0003. Read-only.
    realtime_priority: 0
    # Lockstep: re-publish the waiting state after this long without a step (s), 0.01 .. 10.0.
    lockstep.republish_period: 0.1
    # Publish the simulation time on /clock. Read-only.
    publish_clock: true
    # Simulation time between two /clock messages (s), 0.0 .. 3600.0; 0.0: with every state.
    # The demo uses 0.01: each /clock message costs every node on sim time a callback. Read-only.
    clock_period: 0.0
    # Start (state 0, realtime schedule) only once joint_states has this many matched
    # subscriptions, 0 .. 1000; 0: start at once. Read-only.
    wait_for_subscribers: 0
    # Wall time between that condition and the start (s), 0.0 .. 60.0. Read-only.
    subscriber_settle_time: 1.0
    # --- actuator failure (arm only) ---
    # Joint whose actuator (and brake) fails at failure.time: from then on it gets no torque and
    # swings freely. '' schedules none. Re-armed at each ~/reset (which restores every actuator).
    # Services ~/fail_joint/<name> and ~/restore_joint/<name> (std_srvs/Trigger) do it by hand.
    failure.joint: ''
    # Simulation time of the scheduled failure (s), 0.0 .. 1e6: before the step from state
    # round(failure.time * rate).
    failure.time: 0.0
    # Simulation time at which the run ends: no step after it (s), 0 = until stopped. Read-only.
    stop_time: 0.0
    # Publish the tip position on end_effector (arm only). Read-only.
    publish_end_effector: true
    # Frame of the end_effector point. Read-only.
    frame_id: base_link
