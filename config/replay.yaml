# Parameters of the replay node (robust_adaptive_control.nodes.replay_node).
# Every key is read-only: it is fixed when the node starts.
/**:
  ros__parameters:
    # Bag folder or .mcap file to play (required; e.g. -p bag:=runs/bag_2026_01_01-12_00_00).
    bag: ''
    # Playback speed factor (1), 0.001 .. 1000.0: 2.0 plays twice as fast.
    rate: 1.0
    # Skip this much of the bag from its first message (s), >= 0.0.
    start_offset: 0.0
    # Topics to play (absolute, or relative to /); empty: all topics of the bag.
    topics: []
    # Publish /clock from the bag log time (the bag's own /clock is then not played).
    publish_clock: false
    # Start again at the end, until stopped.
    loop: false
