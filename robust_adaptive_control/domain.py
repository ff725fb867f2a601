"""
The DDS environment of every process we start: a reserved domain, localhost, quick discovery.

ROS domain ids are reserved for the lifetime of a process, so that parallel runs never share one.

This is the mechanism of ROS 2's own tests (``domain_coordinator``, from ament_cmake_ros): id
N in 1..100 is taken by binding the TCP port 32768 + N on this machine; whoever binds it first
holds the id until the socket closes (at the latest when the process exits, however it ends).
The test suite (one id per pytest process, so per xdist worker too), the demo and the
benchmarks reserve their ids this way, and so do ROS 2's own test runs on the same machine.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from contextlib import AbstractContextManager
import os
from pathlib import Path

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


# Fast DDS reads its default participant profile from this file (config/fastdds_discovery.xml).
PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
PROFILE_NAME = 'fastdds_discovery.xml'


def discovery_profile() -> Path:
    """Return the package's Fast DDS discovery profile (installed share folder or source tree)."""
    from robust_adaptive_control.launch_common import config_dir

    return config_dir() / PROFILE_NAME


def use_discovery_profile(env: MutableMapping[str, str]) -> None:
    """
    Point Fast DDS at :func:`discovery_profile` in ``env``, unless the user chose a profile.

    It makes participants announce themselves every 0.1 s for their first 4 s (Fast DDS: 5 times,
    then every 3 s), so processes started a moment apart match in tenths of a second; nothing
    changes once they have. Only for Fast DDS (``RMW_IMPLEMENTATION`` unset or
    ``rmw_fastrtps_cpp``); a ``FASTRTPS_DEFAULT_PROFILES_FILE`` or
    ``FASTDDS_DEFAULT_PROFILES_FILE`` already set is kept.
    """
    if env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return
    if env.get(PROFILES_ENV) or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return
    try:
        path = discovery_profile()
    except FileNotFoundError:
        return
    if path.is_file():
        env[PROFILES_ENV] = str(path)


def domain_environment(domain: int,
                       base: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """
    Return ``base`` (default: this process's environment) on ``domain``, localhost only.

    With the discovery profile (:func:`use_discovery_profile`).
    """
    env = dict(os.environ if base is None else base)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    use_discovery_profile(env)
    return env
