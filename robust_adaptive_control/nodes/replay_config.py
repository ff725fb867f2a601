"""The replay node's parameters as plain data (docs/recording.md, "Replaying"). No ROS."""

from __future__ import annotations

from robust_adaptive_control.settings import ParamSpec

TABLE = [
    ParamSpec('bag', '', 'bag folder or .mcap file to play (required)', read_only=True),
    ParamSpec('rate', 1.0, 'playback speed factor (1): 2.0 plays twice as fast',
              read_only=True, range=(0.001, 1000.0)),
    ParamSpec('start_offset', 0.0, 'skip this much of the bag from its first message (s)',
              read_only=True, range=(0.0, 1.0e9)),
    ParamSpec('publish_clock', False, "publish /clock from the bag log time (the bag's own "
              '/clock is then not played)', read_only=True),
    ParamSpec('loop', False, 'start again at the end, until stopped', read_only=True),
]
