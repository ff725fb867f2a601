"""The package as a ROS 2 user gets it: `colcon build` layout, ament index, installed files."""

import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ET

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'robust_adaptive_control'
EXECUTABLES = ('simulator', 'controller', 'trajectory', 'recorder', 'replay', 'viewer',
               'analyze', 'reproduce', 'singularity_map', 'recover_bag', 'demo', 'view_bag',
               'sweep', 'tune')


def test_executables_installed_into_lib(colcon_install):
    lib = colcon_install / 'lib' / PACKAGE
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f'{exe} missing: `ros2 run {PACKAGE} {name}` would fail'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'


def test_share_layout(colcon_install):
    share = colcon_install / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()
    assert (share / PACKAGE / 'package.xml').is_file()
    configs = sorted(p.name for p in (ROOT / 'config').glob('*.yaml'))
    assert configs, 'config/ has no YAML files'
    for name in configs:
        assert (share / PACKAGE / 'config' / name).is_file(), f'config/{name} not installed'
    for launch in sorted((ROOT / 'launch').glob('*.launch.py')):
        assert (share / PACKAGE / 'launch' / launch.name).is_file(), f'{launch.name} not installed'
    layout = share / PACKAGE / 'layouts' / 'view_layout.json'
    assert layout.is_file(), 'the Foxglove layout is not installed'
    assert layout.read_bytes() == (ROOT / 'layouts' / 'view_layout.json').read_bytes()
    studies = sorted(p.name for p in (ROOT / 'studies').glob('*.yaml'))
    assert studies, 'studies/ has no study file'
    for name in studies:
        assert (share / PACKAGE / 'studies' / name).is_file(), f'studies/{name} not installed'


def test_ament_index_finds_the_install(colcon_install):
    code = ('from ament_index_python.packages import get_package_share_directory as g; '
            f'print(g("{PACKAGE}"))')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(colcon_install))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                         check=True)
    assert Path(out.stdout.strip()) == colcon_install / 'share' / PACKAGE


def test_installed_script_starts(colcon_install):
    """An installed console script imports its entry point (`--help` exits cleanly)."""
    env = dict(os.environ)
    site = next((colcon_install / 'lib').glob('python3*/site-packages'))
    env['PYTHONPATH'] = os.pathsep.join([str(site), env.get('PYTHONPATH', '')])
    result = subprocess.run([sys.executable, str(colcon_install / 'lib' / PACKAGE / 'analyze'),
                             '--help'], capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 0, result.stderr


def test_package_xml_declares_runtime_dependencies():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('export/build_type') == 'ament_python'
    deps = {e.text for e in root.iter('exec_depend')}
    for dep in ('rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'rosgraph_msgs', 'std_srvs',
                'trajectory_msgs', 'diagnostic_msgs', 'visualization_msgs', 'rcl_interfaces',
                'python3-numpy', 'python3-scipy'):
        assert dep in deps, f'package.xml lacks <exec_depend>{dep}</exec_depend>'
