"""Launch the joint_mrac scenario: simulator, controller, trajectory and recorder."""

from robust_adaptive_control.launch_common import scenario_launch_description


def generate_launch_description():
    return scenario_launch_description('joint_mrac')
