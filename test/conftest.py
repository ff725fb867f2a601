"""
Shared pytest fixtures: an isolated DDS domain per run, private rclpy contexts, spin helpers.

Every process that starts DDS in this suite runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and a ``ROS_DOMAIN_ID`` reserved for this pytest process (robust_adaptive_control.domain, the
domain_coordinator mechanism of ROS 2's own tests: one id per process, so per xdist worker too),
so parallel runs never see each other, and with the package's Fast DDS discovery profile (quick
matching, as in the demo). ``RAC_TEST_DOMAIN_ID`` picks the id by hand.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time

from hypothesis import HealthCheck
from hypothesis import settings
import pytest
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.domain import reserve_domain_id
from robust_adaptive_control.planning.singularity_cache import CACHE_ENV
from support import processes

# Set before any test module imports rclpy, so child processes inherit them too. The id stays
# reserved until this process exits.
os.environ.update(domain_environment(
    int(os.environ.get('RAC_TEST_DOMAIN_ID') or reserve_domain_id())))
# Singularity maps go to a cache of this run (never the user's ~/.cache), for the nodes the tests
# start too; removed at the end of the run.
_CACHE = tempfile.mkdtemp(prefix='rac_test_cache_')
os.environ[CACHE_ENV] = _CACHE
# Compiled batch kernels (numba) too: compiled once per run, loaded by every worker process.
os.environ['NUMBA_CACHE_DIR'] = os.path.join(_CACHE, 'numba')

@pytest.fixture
def private_map_cache(tmp_path, monkeypatch):
    """Give one test an empty singularity-map cache: disk in tmp_path/cache, memory cleared."""
    from robust_adaptive_control.planning.singularity_cache import clear_memory_cache
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / 'cache'))
    clear_memory_cache()
    yield tmp_path / 'cache'
    clear_memory_cache()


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


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory):
    """
    Build the package with colcon (from PyPI) once per run; return its install prefix.

    Shared by the package-layout and launch-file tests (one build instead of two).
    """
    root = Path(__file__).resolve().parents[1]
    work = tmp_path_factory.mktemp('colcon')
    colcon = Path(sys.executable).with_name('colcon')
    assert colcon.exists(), 'colcon is a pinned test dependency (requirements.txt)'
    result = subprocess.run(
        [str(colcon), '--log-base', str(work / 'log'), 'build', '--base-paths', str(root),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install'),
         '--packages-select', 'robust_adaptive_control'],
        capture_output=True, text=True, cwd=work, timeout=300)
    assert result.returncode == 0, f'colcon build failed:\n{result.stdout}\n{result.stderr}'
    return work / 'install' / 'robust_adaptive_control'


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


# ---------------------------------------------------------------- processes and shared memory

processes.install()
_SEGMENTS_AT_START = processes.segments()
_LEAKED: list[str] = []
_REMOVED: list[int] = []  # dead DDS shared-memory files removed after each test
# s: a younger lock file may be another run's participant that has not locked it yet (the end of
# the run removes the rest)
SEGMENT_MIN_AGE = 2.0
DEMO_FIXTURES = {'runs', 'stall_run'}  # module fixtures that run demos over DDS
LEAK_GRACE = 5.0  # s a process the test stopped may take to exit before it counts as left


@pytest.fixture(autouse=True)
def no_process_left_behind():
    """
    Fail a test that leaves a process running (killed first, with its process group).

    Processes of module- or session-scoped fixtures that were running before the test are not
    the test's. Whatever a test leaves, the next test starts without it.
    """
    root = os.getpid()
    before = set(processes.related(root))
    segments = processes.segments()
    yield
    new = processes.related(root)
    left = processes.wait_gone(set(new) - before, LEAK_GRACE)
    if left:
        names = [new[pid] for pid in sorted(left)]
        processes.kill(left)
        processes.wait_gone(left, LEAK_GRACE)
        _LEAKED.extend(names)
    # What the test's SIGKILLed participants left in /dev/shm goes now, not at the end of the
    # run: a later participant must not meet a dead one's shared-memory port.
    _REMOVED.append(processes.remove_dead_segments(segments, min_age=SEGMENT_MIN_AGE))
    if left:
        pytest.fail(f'the test left {len(left)} process(es) running (now killed): '
                    + '; '.join(names), pytrace=False)


def pytest_sessionfinish(session, exitstatus):
    """End of the run: kill anything of ours still running, remove dead DDS segments."""
    left = processes.related(os.getpid())
    if left:
        _LEAKED.extend(left.values())
        processes.kill(set(left))
        session.exitstatus = 1
    session.config._rac_removed = (sum(_REMOVED)
                                   + processes.remove_dead_segments(_SEGMENTS_AT_START))
    shutil.rmtree(_CACHE, ignore_errors=True)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say whether anything leaked: processes, and the dead DDS segments removed (each test's)."""
    if _LEAKED:
        terminalreporter.write_line(f'LEAKED {len(_LEAKED)} process(es), killed: '
                                    + '; '.join(_LEAKED), red=True)
    else:
        terminalreporter.write_line('no process left behind')
    removed = getattr(config, '_rac_removed', 0)
    if removed:
        terminalreporter.write_line(f'removed {removed} shared-memory file(s) of DDS '
                                    'participants that died without shutting down')


# ---------------------------------------------------------------- markers

def pytest_collection_finish(session):
    """
    ``-m "not ros"``: make any DDS use fail loudly, so a test missing its ``ros`` marker shows.

    Once every test module is imported: ``rclpy.init`` raises in this process, and a process a
    test starts cannot load rclpy (``RMW_IMPLEMENTATION`` names a middleware that is not there:
    rcl exits with status 102 when it is loaded).
    """
    expression = session.config.getoption('markexpr', '') or ''
    if 'not ros' not in expression:
        return
    import rclpy

    def refuse(*args, **kwargs):
        raise RuntimeError('rclpy.init in a test run with -m "not ros": mark the test ros')

    rclpy.init = refuse
    os.environ['RMW_IMPLEMENTATION'] = 'rmw_none_in_a_not_ros_run'


def pytest_collection_modifyitems(config, items):
    """
    Add the markers that follow from a test's fixtures.

    ``ros``: it uses an rclpy context, directly or through a fixture; ``ros`` and ``slow``: it
    uses a fixture that runs whole demos.
    """
    for item in items:
        names = getattr(item, 'fixturenames', ())
        if 'rclpy_context' in names:
            item.add_marker(pytest.mark.ros)
        if DEMO_FIXTURES & set(names):
            item.add_marker(pytest.mark.ros)
            item.add_marker(pytest.mark.slow)
