"""
The demo's scenarios and their node parameters, shared by ``cli/demo.py`` and ``launch/``.

Each scenario runs the four nodes (``simulator``, ``controller``, ``trajectory``, ``recorder``)
with the installed ``config/<node>.yaml`` files plus the few overrides of
:func:`node_parameters`: the model and law, the reference, the schedule (realtime or lockstep),
the simulator's start condition and the end of the run. The trajectory node exits when its
reference has ended (plus a settling time), and that exit ends the run, so the recorder finishes
its bag. Importing this module needs neither ``launch`` nor rclpy; only
:func:`scenario_launch_description` imports ``launch`` and ``launch_ros`` (used by the
``launch/<scenario>.launch.py`` files, run with ``ros2 launch robust_adaptive_control ...``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import field
from pathlib import Path
from typing import Any

from robust_adaptive_control.recording.names import stamped_path

PACKAGE = 'robust_adaptive_control'
NODES = ('recorder', 'trajectory', 'controller', 'simulator')
"""Node names, in start order: the recorder first and the simulator last, so nothing is lost."""
MODES = ('realtime', 'lockstep')
SETTLE_TIME = 0.5  # s of simulation after the reference ends before the trajectory node exits
START_SETTLE_TIME = 1.0  # s (wall) the simulator waits after its subscribers matched
LAUNCH_SETTLE_TIME = 3.5  # s (wall): the same under ros2 launch, where nothing else waits
LOCKSTEP_TIMEOUT = 30.0  # s (wall): controller state/reference timeouts in lockstep
CLOCK_PERIOD = 0.01  # s of simulation time between /clock messages (100 Hz)
REALTIME_PRIORITY = 20  # SCHED_FIFO priority of the simulator loop where permitted
# The controller runs one SCHED_FIFO level below the simulator: the plant's period comes first,
# the controller's answer next, everything else (recorder, trajectory, the demo) after both.
CONTROLLER_PRIORITY_OFFSET = 1
LOW_PRIORITY_NICE = 10  # added to the recorder and the trajectory node: realtime, no FIFO
LOW_PRIORITY_NODES = ('recorder', 'trajectory')
VIEWER = 'viewer'  # the optional fifth node of a demo run (demo --view), started first
BUSY_WAIT_FIFO = 0.0  # s polled per period under SCHED_FIFO: none, the wake-up is precise
BUSY_WAIT_NORMAL = 0.0  # s at normal priority: sleep (polling gains nothing on 2 cores)


@dataclass(frozen=True)
class DemoScenario:
    """
    One scenario of the demo and of the launch files.

    :param name: the scenario name (``arm_cartesian``, ...), also the launch file's name.
    :param model: plant model, ``arm`` or ``joint``.
    :param law: control law, ``cartesian``, ``mrac`` or ``pd``.
    :param reference: trajectory mode, ``circle`` (tip circle) or ``sine`` (MRAC input).
    :param headless: the :mod:`robust_adaptive_control.scenarios` name of the same run.
    :param duration: default length of the reference (s): one 5 s lap, or the 150 s of
        theory 4.2.
    :param extra: further parameters per node, on top of those of :func:`node_parameters`
        (the actuator-failure scenarios: a fully actuated arm and the failure schedule).
    :param description: one line for ``--help`` and the README.
    """

    name: str
    model: str
    law: str
    reference: str
    headless: str
    duration: float
    extra: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    description: str = ''

    @property
    def run_time(self) -> float:
        """Simulation time of a default run (s): the reference plus the settling time."""
        return self.duration + SETTLE_TIME

    @property
    def headless_scenario(self) -> Any:
        """
        The headless twin: the :data:`..scenarios.SCENARIOS` entry named ``headless``.

        Imported here, not at the top: the launch files import this module, and the headless
        scenarios pull in the whole core.
        """
        from robust_adaptive_control.scenarios import SCENARIOS

        return SCENARIOS[self.headless]


FAILURE_TIME = 2.5  # s: the actuator fails half-way round the 5 s circle
FAILURE_TORQUE_LIMIT = 10.0  # N m per joint, as in the headless failure scenarios
FULLY_ACTUATED = [False, False, False]


def failure_parameters(joint: str, policy: str = 'stop') -> dict[str, dict[str, Any]]:
    """
    Node parameters of a failure scenario: fully actuated arm, ``joint`` fails at 2.5 s.

    The controller runs the fail-over law (failures from the simulator status and from the
    applied efforts), the trajectory node re-plans for the split left by the failure.

    :param joint: the joint name whose actuator fails (``joint1`` .. ``joint3``).
    :param policy: the trajectory node's ``failover.policy``.
    """
    return {
        'simulator': {'arm.passive_joints': FULLY_ACTUATED, 'failure.joint': joint,
                      'failure.time': FAILURE_TIME},
        'controller': {'arm.passive_joints': FULLY_ACTUATED,
                       'arm.torque_limit': [FAILURE_TORQUE_LIMIT] * 3},
        'trajectory': {'arm.passive_joints': FULLY_ACTUATED, 'failover.policy': policy},
    }


# The demo's and the launch files' scenarios (by launch-file name), each naming its headless
# twin in scenarios.SCENARIOS (test_launch_files.py checks every name).
DEMO_SCENARIOS: dict[str, DemoScenario] = {s.name: s for s in (
    DemoScenario('arm_cartesian', 'arm', 'cartesian', 'circle', 'arm_default', 5.0,
                 description='3-link arm, joint 3 passive, robust adaptive Cartesian law, '
                 'default circle'),
    DemoScenario('arm_pd', 'arm', 'pd', 'circle', 'arm_pd', 5.0,
                 description='the same arm and circle with the PD baseline'),
    DemoScenario('joint_mrac', 'joint', 'mrac', 'sine', 'mrac_default', 150.0,
                 description='space-manipulator joint, MRAC with the robust term, sine input'),
    DemoScenario('joint_pd', 'joint', 'pd', 'sine', 'mrac_pd', 150.0,
                 description='the same joint with the PD baseline'),
    DemoScenario('arm_failure', 'arm', 'failover', 'circle', 'arm_failure_joint3_notified',
                 5.0, failure_parameters('joint3'),
                 description='fully actuated arm, joint 3 actuator fails at 2.5 s: switch to '
                 'the underactuated law, the circle stays safe and is kept'),
    DemoScenario('arm_failure_joint2', 'arm', 'failover', 'circle', 'arm_failure_joint2',
                 5.0, failure_parameters('joint2'),
                 description='fully actuated arm, joint 2 actuator fails at 2.5 s: no safe '
                 'Cartesian task is left, the planner stops the reference and the arm brakes'),
)}


@dataclass(frozen=True)
class RealtimeSettings:
    """
    How the realtime loop holds its period: simulator and controller (ignored in lockstep).

    :param priority: SCHED_FIFO priority of the simulator loop, 0 for the normal scheduler.
    :param busy_wait: part of each period that is polled rather than slept (s).
    :param cpu_affinity: the loop's CPUs: the simulator and the controller processes are
        pinned to them (their ``cpu_affinity`` parameter, ``'1'``); empty: left unchanged, and
        the parameter is not passed at all (an empty value on a ``-p name:=`` command line
        would not even be a string).
    """

    priority: int = 0
    busy_wait: float = BUSY_WAIT_NORMAL
    cpu_affinity: tuple[int, ...] = ()

    @classmethod
    def for_priority(cls, priority: int) -> RealtimeSettings:
        """
        Pair ``priority`` with its busy wait (none: the loop sleeps in the executor).

        Nothing is pinned by default: measured with the demo on 2 CPUs, the simulator and the
        controller on one CPU (the controller above the simulator) left 4-7 % of the states
        unanswered, against 0.2-0.5 % unpinned (docs/simulator.md, "Real-time scheduling").
        """
        if priority <= 0:
            return cls(priority, BUSY_WAIT_NORMAL)
        return cls(priority, BUSY_WAIT_FIFO)

    @property
    def controller_priority(self) -> int:
        """
        SCHED_FIFO priority of the controller; 0 (normal scheduler) when the simulator has none.

        One below the simulator's: a simulator priority of 1 leaves none below, and the
        controller then stays on the normal scheduler.
        """
        if self.priority <= 0:
            return 0
        below = self.priority - CONTROLLER_PRIORITY_OFFSET
        return below if below > 0 else 0


def niceness(node: str, mode: str, priority: int = 0) -> int:
    """
    Return the niceness added to a node's process (0 for none).

    :data:`LOW_PRIORITY_NICE` for the recorder and the trajectory node in realtime without
    SCHED_FIFO and for the viewer in realtime, else 0.

    The loop is simulator <-> controller. Without SCHED_FIFO, nice is what orders the processes:
    the recorder and the trajectory node must not take a CPU from the loop. With SCHED_FIFO
    (``priority`` > 0) the loop preempts every normal process anyway, and lowering the recorder
    only starves it against a user's other work, which the loop then pays for: measured on 2
    CPUs with one CPU burner per core, 6 runs each, the simulator overran 19-82 periods per run
    with the recorder and the trajectory node at nice 10 and 5-11 with them at 0 (every band
    held in both; verdict PASS 1/6 against 6/6; docs/simulator.md). In lockstep the loop waits
    for every node, the recorder included, so nothing is lowered there. The viewer (``demo
    --view``) is lowered in every realtime run: it only draws, and a frame it misses costs
    nothing.

    :param node: node name.
    :param mode: ``realtime`` or ``lockstep``.
    :param priority: the simulator's SCHED_FIFO priority, 0 for the normal scheduler.
    """
    lowered = mode == 'realtime' and (node == VIEWER or (node in LOW_PRIORITY_NODES
                                                         and priority <= 0))
    return LOW_PRIORITY_NICE if lowered else 0


def viewer_parameters(scenario: DemoScenario, port: int,
                      simulator: Mapping[str, Any]) -> dict[str, Any]:
    """
    Return the viewer's parameters for a scenario: its plant, port, the simulator's arm data.

    :param port: the WebSocket port (0: any free one).
    :param simulator: the simulator's parameters of the run (:func:`node_parameters`): the
        arm data it sets (e.g. another arm) is drawn as it is simulated.
    """
    from robust_adaptive_control.nodes.viewer_config import TABLE

    names = {row.name for row in TABLE if row.name.startswith(('arm.', 'joint.'))}
    out: dict[str, Any] = {'model': scenario.model, 'port': int(port)}
    out.update({name: value for name, value in simulator.items() if name in names})
    return out


def node_parameters(scenario: DemoScenario, mode: str, *, duration: float | None = None,
                    realtime: RealtimeSettings | None = None, record: bool = True,
                    clock_period: float = CLOCK_PERIOD) -> dict[str, dict[str, Any]]:
    """
    Return the parameters each node gets on top of its ``config/<node>.yaml``.

    - simulator: model, schedule, ``/clock`` every :data:`CLOCK_PERIOD` (the nodes on sim time
      need no more, and each ``/clock`` message costs every such node a callback), and the start
      condition: ``joint_states`` matched by the controller (and the recorder), then
      :data:`START_SETTLE_TIME`; realtime priority and busy wait from ``realtime``.
    - controller: law, model, sim time; in realtime its SCHED_FIFO priority
      (:attr:`RealtimeSettings.controller_priority`, one below the simulator's) and, when set,
      its ``cpu_affinity``; in lockstep long wall-clock timeouts, since the run waits for the
      slowest node and a timeout would publish an effort that answers no state.
    - trajectory: the reference mode, starting at t = 0 of sim time, exiting
      :data:`SETTLE_TIME` after ``duration`` s of reference.

    :param scenario: the scenario.
    :param mode: ``realtime`` or ``lockstep``.
    :param duration: length of the reference (s); None for the scenario's.
    :param realtime: realtime settings; None for the normal scheduler.
    :param record: whether the recorder runs (it is one of the subscribers waited for).
    :param clock_period: simulation time between two ``/clock`` messages (s); 0: every step.
    :return: ``{node: {parameter: value}}`` for the nodes of :data:`NODES` (the recorder's
        ``output`` is left to the caller).
    :raises ValueError: an unknown mode or a duration that is not positive.
    """
    if mode not in MODES:
        raise ValueError(f'mode must be one of {", ".join(MODES)} (got {mode!r})')
    if duration is not None and not duration > 0.0:
        raise ValueError(f'duration must be positive (got {duration} s)')
    realtime = realtime or RealtimeSettings()
    simulator = {'model': scenario.model, 'mode': mode, 'publish_clock': True,
                 'clock_period': clock_period, 'wait_for_subscribers': 2 if record else 1,
                 'subscriber_settle_time': START_SETTLE_TIME}
    if mode == 'realtime':
        simulator.update(realtime_priority=realtime.priority, busy_wait=realtime.busy_wait)
    controller = {'law': scenario.law, 'model': scenario.model, 'use_sim_time': True}
    if mode == 'realtime':
        controller['realtime_priority'] = realtime.controller_priority
        if realtime.cpu_affinity:
            cpus = ','.join(str(int(cpu)) for cpu in realtime.cpu_affinity)
            controller['cpu_affinity'] = simulator['cpu_affinity'] = cpus
    if mode == 'lockstep':
        controller.update(state_timeout=LOCKSTEP_TIMEOUT, reference_timeout=LOCKSTEP_TIMEOUT)
        controller['late.wall_clock'] = False  # deterministic whatever the load
    trajectory = {'mode': scenario.reference, 'start_time': 0.0, 'exit_when_done': True,
                  'duration': float(duration or scenario.duration), 'settle_time': SETTLE_TIME,
                  'use_sim_time': True}
    if mode == 'realtime':
        # The run ends at the same simulation time in every process: the simulator stops
        # stepping where the reference ends (duration + settle time), however late the others
        # notice. (Lockstep waits for every node anyway.)
        simulator['stop_time'] = trajectory['duration'] + SETTLE_TIME
    out = {'recorder': {}, 'trajectory': trajectory, 'controller': controller,
           'simulator': simulator}
    for node, values in scenario.extra.items():
        out[node].update(values)
    return out


def config_dir() -> Path:
    """
    Find the parameter files: the installed share folder, else the source tree's.

    :return: the ``config`` folder holding ``<node>.yaml`` for every node.
    :raises FileNotFoundError: neither exists.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        from ament_index_python.packages import PackageNotFoundError
    except ImportError:
        share = None
    else:
        try:
            share = Path(get_package_share_directory(PACKAGE)) / 'config'
        except (PackageNotFoundError, OSError):  # OSError: no AMENT_PREFIX_PATH at all
            share = None
    source = Path(__file__).resolve().parents[1] / 'config'
    for folder in (share, source):
        if folder is not None and (folder / 'simulator.yaml').is_file():
            return folder
    raise FileNotFoundError(f'no config folder with simulator.yaml: not installed ({share}) '
                            f'and not in the source tree ({source})')


def config_file(node: str) -> Path:
    """Return ``config/<node>.yaml`` (see :func:`config_dir`)."""
    return config_dir() / f'{node}.yaml'


def _nodes_for(context: Any, scenario: str) -> list[Any]:
    """OpaqueFunction body: the nodes with the launch arguments' values, and the end rules."""
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    spec = DEMO_SCENARIOS[scenario]
    mode = LaunchConfiguration('mode').perform(context)
    record = LaunchConfiguration('record').perform(context).lower() == 'true'
    duration = float(LaunchConfiguration('duration').perform(context))
    priority = int(LaunchConfiguration('realtime_priority').perform(context))
    overrides = node_parameters(spec, mode, duration=duration if duration > 0.0 else None,
                                realtime=RealtimeSettings.for_priority(priority), record=record)
    # Nodes started together discover each other within Fast DDS's 3 s announcement period:
    # the recorder may see the controller's topics that late, so the simulator waits longer.
    overrides['simulator']['subscriber_settle_time'] = LAUNCH_SETTLE_TIME
    # A fixed default name would make every second launch in a folder fail (the recorder
    # never overwrites a bag): time-stamped, like rosbag2's own default.
    overrides['recorder']['output'] = (LaunchConfiguration('bag').perform(context)
                                       or str(stamped_path(f'{scenario}_')))
    names = [name for name in NODES if record or name != 'recorder']
    if LaunchConfiguration('view').perform(context).lower() == 'true':
        port = int(LaunchConfiguration('view_port').perform(context))
        overrides[VIEWER] = viewer_parameters(spec, port, overrides['simulator'])
        overrides['simulator']['wait_for_subscribers'] += 1  # the viewer reads joint_states
        names.insert(0, VIEWER)
    nodes = {name: Node(package=PACKAGE, executable=name, name=name, output='screen',
                        parameters=[str(config_file(name)), overrides[name]],
                        **_nice_prefix(name, mode, priority))
             for name in names}
    return [*nodes.values(), *_end_rules(nodes)]


def _nice_prefix(node: str, mode: str, priority: int) -> dict[str, str]:
    """``prefix='nice -n 10'`` for a node run at lower priority (:func:`niceness`), else none."""
    nice = niceness(node, mode, priority)
    return {'prefix': f'nice -n {nice}'} if nice else {}


def _end_rules(nodes: dict[str, Any]) -> list[Any]:
    """
    Stop simulator and controller when the trajectory exits; end the launch when they exit.

    The recorder is stopped last (by the shutdown), so it records the last states. Once the
    reference has ended, the shutdown waits for both the simulator and the controller: a second
    SIGINT while a node shuts down would end it abruptly. Before that, any node that exits ends
    the launch at once, with its name in the reason.
    """
    import signal as signals

    from launch.actions import EmitEvent
    from launch.actions import RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import matches_action
    from launch.events import Shutdown
    from launch.events.process import SignalProcess

    stopping = ('simulator', 'controller')
    state: dict[str, Any] = {'ended': False, 'exited': set(), 'shutdown': False}

    def shutdown(reason: str) -> list[Any]:
        # Once: a second Shutdown would send the nodes still stopping a second SIGINT.
        if state['shutdown']:
            return []
        state['shutdown'] = True
        return [EmitEvent(event=Shutdown(reason=reason))]

    def end_of_reference(event: Any, context: Any) -> list[Any]:
        if event.returncode != 0 or state['shutdown']:
            return shutdown(f'the trajectory node exited with status {event.returncode}')
        state['ended'] = True
        return [EmitEvent(event=SignalProcess(signal_number=signals.SIGINT,
                                              process_matcher=matches_action(nodes[name])))
                for name in stopping]

    def node_exit(name: str) -> Any:
        def on_exit(event: Any, context: Any) -> list[Any]:
            state['exited'].add(name)
            if state['ended'] and name in stopping:
                if not set(stopping) <= state['exited']:
                    return []
                return shutdown('the reference has ended')
            return shutdown(f'the {name} node exited with status {event.returncode}')
        return on_exit

    rules = [RegisterEventHandler(OnProcessExit(target_action=nodes['trajectory'],
                                                on_exit=end_of_reference))]
    rules += [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=node_exit(name)))
              for name, node in nodes.items() if name != 'trajectory']
    return rules


def scenario_launch_description(scenario: str) -> Any:
    """
    Build the LaunchDescription of one scenario: recorder, trajectory, controller, simulator.

    Launch arguments: ``mode`` (realtime | lockstep), ``record`` (true | false), ``bag``
    (output folder, must not exist; default ``runs/<scenario>_<YYYY_MM_DD-HH_MM_SS>``),
    ``duration`` (s of reference; 0 = the scenario's), ``realtime_priority`` (SCHED_FIFO
    priority of the simulator, 0 = normal scheduler; the controller gets one less, see
    :attr:`RealtimeSettings.controller_priority`), ``view`` (true | false: also the viewer,
    the run live in Foxglove) and ``view_port`` (its port, 8765). In realtime the recorder and
    the trajectory node run under ``nice -n 10`` without SCHED_FIFO, the viewer always
    (:func:`niceness`). The trajectory node's exit (the end of the
    reference) stops the simulator and the controller with SIGINT; once both have exited the
    launch shuts down, which stops the recorder (it finishes its bag). Any other node's exit
    shuts the launch down at once.

    :param scenario: a key of :data:`DEMO_SCENARIOS`.
    :return: the ``launch.LaunchDescription``.
    """
    from launch.actions import DeclareLaunchArgument
    from launch.actions import OpaqueFunction

    from launch import LaunchDescription

    if scenario not in DEMO_SCENARIOS:
        raise ValueError(f'unknown scenario {scenario!r}; choose one of {list(DEMO_SCENARIOS)}')
    spec = DEMO_SCENARIOS[scenario]
    return LaunchDescription([
        DeclareLaunchArgument('mode', default_value='realtime', choices=list(MODES),
                              description='simulator schedule: realtime or lockstep'),
        DeclareLaunchArgument('record', default_value='true', choices=['true', 'false'],
                              description='record every topic of the run to an MCAP bag'),
        DeclareLaunchArgument('bag', default_value='',
                              description=f'output bag folder (must not exist yet); empty: '
                                          f'runs/{scenario}_<YYYY_MM_DD-HH_MM_SS>'),
        DeclareLaunchArgument('duration', default_value='0.0',
                              description=f'seconds of reference; 0: {spec.duration:g} s'),
        DeclareLaunchArgument('realtime_priority', default_value='0',
                              description='SCHED_FIFO priority of the realtime simulator, '
                                          'the controller one less (needs root or an rtprio '
                                          'limit); 0: normal scheduler'),
        DeclareLaunchArgument('view', default_value='false', choices=['true', 'false'],
                              description='also start the viewer: the run live in Foxglove '
                                          'on ws://127.0.0.1:<view_port>'),
        DeclareLaunchArgument('view_port', default_value='8765',
                              description="the viewer's WebSocket port (0: any free one)"),
        OpaqueFunction(function=lambda context: _nodes_for(context, scenario)),
    ])
