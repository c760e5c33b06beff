"""
The package is what colcon, ros2 run and rosdep expect on a robot's computer.

These guard the traps of ament_python packaging: a manifest catkin_pkg cannot parse turns the
package silently into a plain Python one (no AMENT_PREFIX_PATH hook, invisible to ros2 run);
executables outside lib/<package> are not found by ros2 run; config files that are not
installed cannot be passed to --params-file.
"""

import ast
import glob
import os
import subprocess
import sys

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from catkin_pkg.package import parse_package

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = 'snake_path_follower'
EXECUTABLES = {'planner', 'hardware_bridge', 'mock_robot', 'path_publisher', 'demo', 'reproduce',
               'bench'}


def console_scripts():
    """Entry point names and targets declared in setup.py, read without running it."""
    tree = ast.parse(open(os.path.join(ROOT, 'setup.py')).read())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [ast.literal_eval(item) for item in value.elts]
                    return dict(
                        (part.strip() for part in entry.split('=')) for entry in entries)
    raise AssertionError('setup.py declares no console_scripts')


def test_manifest_parses_with_catkin_pkg_as_ament_python():
    package = parse_package(ROOT)
    assert package.name == PACKAGE
    assert package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    assert package.licenses and package.licenses[0] != 'TODO'
    assert 'TODO' not in package.description and len(package.description) > 40
    depends = {dep.name for dep in package.exec_depends}
    assert {'rclpy', 'nav_msgs', 'sensor_msgs', 'diagnostic_msgs', 'std_srvs',
            'visualization_msgs', 'python3-numpy', 'python3-can', 'canopen-pip'} <= depends
    test_depends = {dep.name for dep in package.test_depends}
    assert {'ament_flake8', 'ament_pep257', 'python3-pytest', 'python3-mypy'} <= test_depends


def test_the_license_file_is_the_license_the_manifest_names():
    license_name = parse_package(ROOT).licenses[0]
    assert license_name == 'Apache-2.0'
    with open(os.path.join(ROOT, 'LICENSE'), encoding='utf-8') as stream:
        text = stream.read()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
    assert "license='Apache-2.0'" in open(os.path.join(ROOT, 'setup.py')).read()


def test_setup_declares_every_executable():
    scripts = console_scripts()
    assert set(scripts) == EXECUTABLES
    for name, target in scripts.items():
        module, _, function = target.partition(':')
        assert module.startswith(PACKAGE + '.') and function == 'main', (name, target)


def test_setup_cfg_puts_executables_where_ros2_run_looks():
    setup_cfg = open(os.path.join(ROOT, 'setup.cfg')).read()
    assert f'script_dir=$base/lib/{PACKAGE}' in setup_cfg
    assert f'install_scripts=$base/lib/{PACKAGE}' in setup_cfg


def test_installed_tree_is_an_ament_package():
    prefix = get_package_prefix(PACKAGE)
    share = get_package_share_directory(PACKAGE)
    marker = os.path.join(prefix, 'share', 'ament_index', 'resource_index', 'packages', PACKAGE)
    assert os.path.isfile(marker), 'ament index entry missing'
    assert os.path.isfile(os.path.join(share, 'package.xml'))
    # The hook that puts this prefix on AMENT_PREFIX_PATH when install/setup.bash is sourced;
    # colcon writes it only for packages it recognised as ament_python.
    hook = os.path.join(share, 'hook', 'ament_prefix_path.dsv')
    assert os.path.isfile(hook), 'no AMENT_PREFIX_PATH hook: colcon did not see an ament package'
    assert 'AMENT_PREFIX_PATH' in open(hook).read()


def test_installed_config_files_match_the_sources():
    share = get_package_share_directory(PACKAGE)
    sources = sorted(glob.glob(os.path.join(ROOT, 'config', '*.yaml')))
    assert sources, 'no config/*.yaml in the source tree'
    for source in sources:
        installed = os.path.join(share, 'config', os.path.basename(source))
        assert os.path.isfile(installed), f'{installed} not installed'
        assert open(installed).read() == open(source).read(), f'{installed} is stale'


def test_every_executable_is_installed_under_lib_package():
    lib = os.path.join(get_package_prefix(PACKAGE), 'lib', PACKAGE)
    for name in EXECUTABLES:
        path = os.path.join(lib, name)
        assert os.access(path, os.X_OK), f'{path} missing or not executable'


def test_the_libraries_below_the_nodes_do_not_import_ros():
    # A scientist calls the core from a notebook without ROS; the CAN side is tested alone;
    # the planner's logic (planning/) runs without a ROS graph. Every module of those
    # subpackages is imported, and the two shared modules beside them (test_layers.py checks
    # the same from the sources, line by line).
    probe = ('import sys, pkgutil, importlib, snake_path_follower.core; '
             'import snake_path_follower.hardware as hw, snake_path_follower.planning as pl; '
             'import snake_path_follower.robot_description, snake_path_follower.path_files; '
             '[importlib.import_module(m.name) for p in (hw, pl) for m in pkgutil.walk_packages('
             'p.__path__, p.__name__ + ".")]; '
             'tops = {m.split(".")[0] for m in sys.modules}; '
             'bad = sorted(t for t in tops if t.startswith(("rclpy", "rcl_", "rosidl", "ament_"))'
             ' or t.endswith(("_msgs", "_srvs"))); '
             'print(bad); sys.exit(1 if bad else 0)')
    result = subprocess.run([sys.executable, '-c', probe], cwd=ROOT, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
