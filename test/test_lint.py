"""Static checks: ruff with the ament_flake8-matched configuration in ruff.toml."""

from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    exe = Path(sys.executable).with_name('ruff')
    if exe.exists():
        return [str(exe)]
    found = shutil.which('ruff')
    assert found, 'ruff is not installed: it is a pinned test dependency (requirements.txt)'
    return [found]


@pytest.mark.linter
def test_ruff_clean():
    result = subprocess.run([*_ruff(), 'check', '--no-cache', str(ROOT)], capture_output=True,
                            text=True, cwd=ROOT)
    assert result.returncode == 0, f'ruff found problems:\n{result.stdout}\n{result.stderr}'


@pytest.mark.linter
def test_core_never_imports_rclpy(tmp_path):
    """The banned-api rule fires on the core layer (guards against a broken ruff.toml)."""
    # Linted from stdin as if it were a core file: nothing is written into the source tree.
    source = ('"""Probe."""\n\nimport rclpy  # noqa: F401\nfrom sensor_msgs.msg import '
              'JointState  # noqa: F401\n')
    result = subprocess.run(
        [*_ruff(), 'check', '--no-cache', '--select', 'TID251', '--stdin-filename',
         'robust_adaptive_control/dynamics/_lint_probe.py', '-'], input=source,
        capture_output=True, text=True, cwd=ROOT)
    assert result.returncode != 0
    assert result.stdout.count('TID251') == 2, result.stdout
