"""The recorder node's parameters as plain data (docs/recording.md has the rules). No ROS."""

from __future__ import annotations

from robust_adaptive_control.recording.bag_writer import DEFAULT_CHUNK_SIZE
from robust_adaptive_control.settings import ParamSpec

# Relative names resolve in the recorder's namespace, as the publishing nodes' names do.
DEFAULT_TOPICS = [
    'joint_states', 'effort_commands', 'end_effector', 'reference', 'controller/state',
    'controller/failures', 'trajectory/path', 'simulator/status', 'diagnostics', '/clock',
    '/parameter_events']

TABLE = [
    ParamSpec('topics', DEFAULT_TOPICS,
              'topics to record; relative names resolve in the node namespace', read_only=True),
    ParamSpec('output', '', 'bag folder to create (must not exist); empty: '
              'runs/bag_<YYYY_MM_DD-HH_MM_SS> under the working directory', read_only=True),
    ParamSpec('compression', 'zstd', 'MCAP chunk compression', read_only=True,
              constraints='one of none, zstd, lz4'),
    ParamSpec('chunk_size', DEFAULT_CHUNK_SIZE, 'bytes of messages per MCAP chunk (B)',
              read_only=True, range=(4096, 1 << 30)),
    ParamSpec('flush_period', 0.1, 'period of closing the open chunk and flushing it to the OS '
              '(s): a killed recorder loses at most about this much', read_only=True,
              range=(0.01, 10.0)),
    ParamSpec('discovery_period', 0.5, 'period of looking for publishers of the topics not '
              'subscribed yet (s)', read_only=True, range=(0.05, 60.0)),
]
