"""
The type check: mypy over the core, the shared modules, planning/ and nodes/ (setup.cfg [mypy]).

mypy runs as `python -m mypy` in a subprocess (its own process: no state shared with the
rclpy tests of this pytest process), with a cache in the test's temporary folder so the
source tree stays clean.
"""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'setup.cfg')
CHECKED = [
    'snake_path_follower/core',
    'snake_path_follower/robot_description.py',
    'snake_path_follower/path_files.py',
    'snake_path_follower/hardware',
    'snake_path_follower/planning',
    'snake_path_follower/nodes',
]


def mypy(paths, cache_dir):
    """Run mypy with the package's configuration; return (exit status, output)."""
    result = subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', CONFIG, '--cache-dir', str(cache_dir),
         '--no-color-output', '--no-error-summary', *paths],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    return result.returncode, result.stdout + result.stderr


def test_the_package_type_checks(tmp_path):
    status, output = mypy(CHECKED, tmp_path / 'cache')
    assert status == 0, f'mypy found type errors:\n{output}'


def test_the_configuration_reports_errors(tmp_path):
    # The same configuration on a module with one error, in an unannotated function (which
    # mypy skips unless check_untyped_defs): a check that cannot fail is no check.
    probe = tmp_path / 'probe_module.py'
    probe.write_text('def unannotated():\n    count: int = 0\n    count = "one"\n'
                     '    return count\n')
    status, output = mypy([str(probe)], tmp_path / 'cache')
    assert status == 1 and 'probe_module.py:3: error: Incompatible types' in output, output
