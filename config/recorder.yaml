# Parameters of the recorder node (robust_adaptive_control.nodes.recorder_node).
# Every key is read-only: it is fixed when the node starts.
/**:
  ros__parameters:
    # Topics to record. Relative names resolve in the recorder's namespace (like the publishers').
    topics:
      - joint_states
      - effort_commands
      - end_effector
      - reference
      - controller/state
      - controller/failures
      - trajectory/path
      - simulator/status
      - diagnostics
      - /clock
      - /parameter_events
    # Bag folder to create; it must not exist. Empty: runs/bag_<YYYY_MM_DD-HH_MM_SS>.
    output: ''
    # MCAP chunk compression: none, zstd or lz4.
    compression: zstd
    # Bytes of messages per MCAP chunk (B), 4096 .. 1073741824.
    chunk_size: 786432
    # Period of closing the open chunk and flushing it to the OS (s), 0.01 .. 10.0.
    # A recorder killed with SIGKILL loses at most about this much (recover with recover_bag).
    flush_period: 0.1
    # Period of looking for publishers of topics not subscribed yet (s), 0.05 .. 60.0.
    discovery_period: 0.5
