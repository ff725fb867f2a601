"""
Launch descriptions shared by the scenario launch files in ``launch/`` (needs ``launch_ros``).

Each ``launch/<scenario>.launch.py`` calls :func:`scenario_launch_description` with its model and
law. Parameters come from the installed ``config/*.yaml`` files; launch arguments override
the few that define a scenario. The trajectory node exits when its reference has ended (plus a
settling time), and that exit shuts the whole launch down, so the recorder finalises its bag.
"""

import os

SCENARIOS = {
    'arm_cartesian': {'model': 'arm', 'law': 'cartesian', 'reference': 'circle'},
    'arm_pd': {'model': 'arm', 'law': 'pd', 'reference': 'circle'},
    'joint_mrac': {'model': 'joint', 'law': 'mrac', 'reference': 'sine'},
    'joint_pd': {'model': 'joint', 'law': 'pd', 'reference': 'sine'},
}


def _config(share: str, name: str) -> str:
    return os.path.join(share, 'config', f'{name}.yaml')


def scenario_launch_description(scenario: str, extra_simulator: dict | None = None,
                                extra_controller: dict | None = None):
    """
    Build the LaunchDescription of one scenario: simulator, controller, trajectory, recorder.

    Launch arguments: ``mode`` (realtime|lockstep), ``record`` (true|false), ``bag`` (output
    folder; default ``runs/<scenario>_<time>``), ``duration`` (s of reference; 0 = the config's).

    :param scenario: a key of :data:`SCENARIOS`.
    :param extra_simulator: parameter overrides for the simulator (e.g. a failure schedule).
    :param extra_controller: parameter overrides for the controller.
    """
    from ament_index_python.packages import get_package_share_directory
    from launch.actions import DeclareLaunchArgument
    from launch.actions import EmitEvent
    from launch.actions import RegisterEventHandler
    from launch.conditions import IfCondition
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from launch import LaunchDescription

    spec = SCENARIOS[scenario]
    share = get_package_share_directory('robust_adaptive_control')
    mode = LaunchConfiguration('mode')
    args = [
        DeclareLaunchArgument('mode', default_value='realtime',
                              description='simulator schedule: realtime or lockstep'),
        DeclareLaunchArgument('record', default_value='true',
                              description='record every topic of the run to an MCAP bag'),
        DeclareLaunchArgument('bag', default_value=os.path.join('runs', f'{scenario}_bag'),
                              description='output bag folder (must not exist yet)'),
    ]
    sim_time = {'use_sim_time': True}
    simulator = Node(
        package='robust_adaptive_control', executable='simulator', name='simulator',
        output='screen',
        parameters=[_config(share, 'simulator'),
                    {'model': spec['model'], 'mode': mode, 'publish_clock': True,
                     **(extra_simulator or {})}])
    controller = Node(
        package='robust_adaptive_control', executable='controller', name='controller',
        output='screen',
        parameters=[_config(share, 'controller'),
                    {'law': spec['law'], 'model': spec['model'], **sim_time,
                     **(extra_controller or {})}])
    trajectory = Node(
        package='robust_adaptive_control', executable='trajectory', name='trajectory',
        output='screen',
        parameters=[_config(share, 'trajectory'),
                    {'mode': spec['reference'], 'start_time': 0.0, 'exit_when_done': True,
                     **sim_time}])
    recorder = Node(
        package='robust_adaptive_control', executable='recorder', name='recorder',
        output='screen', condition=IfCondition(LaunchConfiguration('record')),
        parameters=[_config(share, 'recorder'), {'output': LaunchConfiguration('bag')}])
    stop_at_end = RegisterEventHandler(OnProcessExit(
        target_action=trajectory,
        on_exit=[EmitEvent(event=Shutdown(reason='the reference has ended'))]))
    return LaunchDescription([*args, recorder, trajectory, controller, simulator, stop_at_end])
