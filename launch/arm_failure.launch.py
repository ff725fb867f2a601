"""Launch the arm_failure scenario: simulator, controller, trajectory and recorder."""

from robust_adaptive_control.launch_common import scenario_launch_description


def generate_launch_description():
    return scenario_launch_description('arm_failure')
