"""
ROS domain ids reserved for the lifetime of a process, so that parallel runs never share one.

This is the mechanism of ROS 2's own tests (``domain_coordinator``, from ament_cmake_ros): id
N in 1..100 is taken by binding the TCP port 32768 + N on this machine; whoever binds it first
holds the id until the socket closes (at the latest when the process exits, however it ends).
The test suite (one id per pytest process, so per xdist worker too), the demo and the
benchmarks reserve their ids this way, and so do ROS 2's own test runs on the same machine.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
import os

from domain_coordinator import domain_id as _coordinated_domain_id

_held: list[AbstractContextManager[int]] = []


def reserve_domain_id() -> int:
    """Reserve a free domain id in 1..100 until :func:`release_domain_ids` or exit; return it."""
    lease = _coordinated_domain_id()
    value = lease.__enter__()
    _held.append(lease)
    return value


def release_domain_ids() -> None:
    """Give back every id this process reserved."""
    while _held:
        _held.pop().__exit__(None, None, None)


def domain_environment(domain: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """Return ``base`` (default: this process's environment) on ``domain``, localhost only."""
    env = dict(os.environ if base is None else base)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return env
