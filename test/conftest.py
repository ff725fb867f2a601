"""
Shared pytest fixtures: an isolated DDS domain per run, private rclpy contexts, spin helpers.

Every process that starts DDS in this suite runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and a ``ROS_DOMAIN_ID`` reserved for this pytest process (robust_adaptive_control.domain, the
domain_coordinator mechanism of ROS 2's own tests: one id per process, so per xdist worker too),
so parallel runs never see each other. ``RAC_TEST_DOMAIN_ID`` picks the id by hand.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from hypothesis import HealthCheck
from hypothesis import settings
import pytest
from robust_adaptive_control.domain import reserve_domain_id

# Set before any test module imports rclpy, so child processes inherit them too. The id stays
# reserved until this process exits.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('RAC_TEST_DOMAIN_ID') or str(reserve_domain_id())

settings.register_profile(
    'ci', max_examples=30, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow])
settings.register_profile('dev', max_examples=100, deadline=None)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))


@pytest.fixture
def rclpy_context():
    """Yield a private, initialised rclpy context; shut it down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def executor(rclpy_context):
    """Yield a SingleThreadedExecutor on the private context; destroy its nodes afterwards."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=rclpy_context)
    try:
        yield ex
    finally:
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown(timeout_sec=1.0)


@pytest.fixture
def make_node(rclpy_context, executor):
    """Build a node class with the test context, add it to the executor, and return it."""

    def _make(cls, *args, **kwargs):
        kwargs.setdefault('context', rclpy_context)
        node = cls(*args, **kwargs)
        executor.add_node(node)
        return node

    return _make


def spin_until(executor, predicate, timeout_sec: float = 10.0, message: str = '') -> None:
    """
    Spin ``executor`` until ``predicate()`` is true or ``timeout_sec`` passes, then assert.

    :param executor: an rclpy executor holding the nodes under test.
    :param predicate: zero-argument callable, polled after each ``spin_once``.
    :param timeout_sec: deadline on the monotonic clock (s).
    :param message: explanation shown if the deadline passes.
    """
    deadline = time.monotonic() + timeout_sec
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_sec} s: {message}')
        executor.spin_once(timeout_sec=0.01)


@pytest.fixture
def spin():
    """Return :func:`spin_until` so tests can use it without importing conftest."""
    return spin_until


class CpuLoad:
    """
    CPU-burning processes at normal priority, one per CPU: a user's busy machine.

    Started by :meth:`start`, always ended by :meth:`stop` (the fixture does it in its
    teardown, whatever the test did).
    """

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, count: int | None = None) -> CpuLoad:
        """Start ``count`` burners (default: one per CPU this process may use)."""
        count = len(os.sched_getaffinity(0)) if count is None else count
        for _ in range(count):
            self.procs.append(subprocess.Popen(
                [sys.executable, '-c', 'while True: pass'], stdin=subprocess.DEVNULL,
                start_new_session=True))
        return self

    def stop(self) -> None:
        """Kill every burner and wait for it."""
        for proc in self.procs:
            proc.kill()
        for proc in self.procs:
            proc.wait()
        self.procs.clear()

    def __enter__(self) -> CpuLoad:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@pytest.fixture
def cpu_load():
    """Return a :class:`CpuLoad` whose burners are killed after the test."""
    load = CpuLoad()
    try:
        yield load
    finally:
        load.stop()
