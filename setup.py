from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'robust_adaptive_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'),
         glob('config/*.yaml') + glob('config/*.xml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'layouts'), glob('layouts/*.json')),
        (os.path.join('share', package_name, 'studies'), glob('studies/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'mcap', 'mcap-ros2-support', 'PyYAML',
                      'matplotlib', 'ros-domain-coordinator', 'foxglove-sdk', 'numba',
                      'distributed', 'pyarrow', 'tqdm', 'optuna'],
    zip_safe=True,
    maintainer='robust_adaptive_control developers',
    maintainer_email='maintainers@robust-adaptive-control.invalid',
    description='Robust adaptive control of underactuated manipulators and a space-manipulator '
                'joint, with simulator, trajectory planner, recording and analysis for ROS 2.',
    license='Apache-2.0',
    extras_require={'test': ['pytest', 'hypothesis', 'rosbags', 'ruff', 'colcon-core',
                             'colcon-ros', 'websockets', 'protobuf']},
    entry_points={
        'console_scripts': [
            'simulator = robust_adaptive_control.nodes.simulator_node:main',
            'controller = robust_adaptive_control.nodes.controller_node:main',
            'trajectory = robust_adaptive_control.nodes.trajectory_node:main',
            'recorder = robust_adaptive_control.nodes.recorder_node:main',
            'replay = robust_adaptive_control.nodes.replay_node:main',
            'viewer = robust_adaptive_control.nodes.viewer_node:main',
            'analyze = robust_adaptive_control.cli.analyze:main',
            'reproduce = robust_adaptive_control.cli.reproduce:main',
            'singularity_map = robust_adaptive_control.cli.singularity_map:main',
            'recover_bag = robust_adaptive_control.cli.recover_bag:main',
            'demo = robust_adaptive_control.cli.demo:main',
            'view_bag = robust_adaptive_control.cli.view_bag:main',
            'sweep = robust_adaptive_control.cli.sweep:main',
            'tune = robust_adaptive_control.cli.tune:main',
        ],
    },
)
