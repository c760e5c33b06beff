"""The usual ament lint checks, over the package, its tests and setup.py."""

import os

import ament_flake8
from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SOURCES = [os.path.join(ROOT, name) for name in ('snake_path_follower', 'test', 'setup.py')]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(tmp_path):
    # ament's own configuration, in one process: flake8's worker processes, forked from this
    # pytest process after in-process rclpy tests ran, can crash and leave the pool waiting
    # forever (seen on this project's machines).
    default = os.path.join(os.path.dirname(ament_flake8.__file__), 'configuration',
                           'ament_flake8.ini')
    config = tmp_path / 'flake8.ini'
    with open(default, encoding='utf-8') as stream:
        config.write_text(stream.read().rstrip('\n') + '\njobs = 1\n')
    rc, errors = flake8_main(argv=['--config', str(config), *SOURCES])
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = pep257_main(argv=SOURCES)
    assert rc == 0, 'Found docstring style errors (see the output above)'
