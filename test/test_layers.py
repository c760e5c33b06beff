"""
The package's layers, read from the sources (nothing is imported): imports only go downward.

Bottom to top (doc/CONTRACTS.md, "Module boundaries"):
    core         the method (numpy only)
    shared       robot_description (the one validated record of the robot; it builds the
                 core's SnakeModel, and hardware's bus_config is built from it) and path_files
                 (paths from YAML/CSV files and the named scenarios; the path_publisher node
                 and the demo read them)
    hardware     the CAN side
    planning     the planner's logic
    nodes        the rclpy adapters
    tools        demo, reproduce, bench and the helpers only they use
A module may import its own layer and the layers below it, never one above; below nodes
nothing imports rclpy or a ROS message package. Every import counts, also one inside a
function: a lazy import is still a dependency.
"""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = 'snake_path_follower'
LAYERS = ('core', 'shared', 'hardware', 'planning', 'nodes', 'tools')
# Modules directly in the package folder, by the layer they belong to.
TOP_LEVEL = {
    PACKAGE: 'core',  # the package's __init__.py: a docstring, no imports
    PACKAGE + '.robot_description': 'shared',
    PACKAGE + '.path_files': 'shared',
}
# The layers whose modules must work without ROS (a notebook, the CAN side tested alone).
ROS_FREE = ('core', 'shared', 'hardware', 'planning')
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'rosidl_parser', 'rosgraph_msgs',
               'builtin_interfaces', 'ament_index_python', 'launch', 'launch_ros', 'rosbag2_py')
# A module over MAX_LINES says why in its docstring, in these words.
MAX_LINES = 500
LONG_MODULE_REASON = 'over 500 lines because'


def package_modules():
    """Yield (module name, file path) for every .py file of the package."""
    for folder, dirs, files in os.walk(os.path.join(ROOT, PACKAGE)):
        dirs[:] = sorted(d for d in dirs if d != '__pycache__')
        for name in sorted(files):
            if not name.endswith('.py'):
                continue
            path = os.path.join(folder, name)
            parts = os.path.relpath(path, ROOT)[:-len('.py')].split(os.sep)
            if parts[-1] == '__init__':
                parts = parts[:-1]
            yield '.'.join(parts), path


MODULES = dict(package_modules())


def layer_of(module):
    """Return the layer of a package module (its subpackage, or TOP_LEVEL's entry)."""
    if module in TOP_LEVEL:
        return TOP_LEVEL[module]
    parts = module.split('.')
    if len(parts) > 1 and parts[1] in LAYERS and parts[1] != 'shared':
        return parts[1]
    raise AssertionError(f'{module} belongs to no layer: add it to TOP_LEVEL or a subpackage')


def imports_of(module, path):
    """Yield (line, imported name) for every import in the file, relative ones resolved."""
    with open(path, encoding='utf-8') as stream:
        source = stream.read()
    yield from imports_in(module, source, os.path.basename(path) == '__init__.py')


def imports_in(module, source, is_package=False):
    """Yield (line, imported name) for every import in a module's source."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split('.')
                drop = node.level - 1 if is_package else node.level
                base = base[:len(base) - drop] if drop else base
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            # `from package import module` imports that module.
            for alias in node.names:
                candidate = f'{target}.{alias.name}'
                yield node.lineno, candidate if candidate in MODULES else target


def internal_target(name):
    """Return the package module an import names (the longest known prefix), or None."""
    parts = name.split('.')
    while parts:
        candidate = '.'.join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def is_ros(name):
    top = name.split('.')[0]
    return top in ROS_MODULES or top.endswith(('_msgs', '_srvs')) or top.startswith('rcl')


def where(path, line):
    return f'{os.path.relpath(path, ROOT)}:{line}'


def test_every_module_has_a_layer():
    for module in MODULES:
        assert layer_of(module) in LAYERS


def test_imports_only_go_downward():
    offences = []
    for module, path in MODULES.items():
        own = LAYERS.index(layer_of(module))
        for line, name in imports_of(module, path):
            target = internal_target(name) if name.split('.')[0] == PACKAGE else None
            if target is None:
                continue
            if LAYERS.index(layer_of(target)) > own:
                offences.append(f'{where(path, line)}: {module} ({layer_of(module)}) imports '
                                f'{target} ({layer_of(target)})')
    print('\n'.join(offences))
    assert not offences, 'imports going up a layer:\n' + '\n'.join(offences)


def test_nothing_outside_tools_imports_tools():
    offences = [f'{where(path, line)}: {module} imports {name}'
                for module, path in MODULES.items() if layer_of(module) != 'tools'
                for line, name in imports_of(module, path)
                if name == PACKAGE + '.tools' or name.startswith(PACKAGE + '.tools.')]
    print('\n'.join(offences))
    assert not offences, 'tools imported from below:\n' + '\n'.join(offences)


def test_nothing_below_nodes_imports_ros():
    offences = [f'{where(path, line)}: {module} ({layer_of(module)}) imports {name}'
                for module, path in MODULES.items() if layer_of(module) in ROS_FREE
                for line, name in imports_of(module, path) if is_ros(name)]
    print('\n'.join(offences))
    assert not offences, 'ROS imported below the nodes:\n' + '\n'.join(offences)


def test_no_module_is_over_500_lines_without_a_reason():
    offences = []
    for module, path in MODULES.items():
        with open(path, encoding='utf-8') as stream:
            text = stream.read()
        lines = text.count('\n')
        docstring = ast.get_docstring(ast.parse(text)) or ''
        if lines > MAX_LINES and \
                LONG_MODULE_REASON not in ' '.join(docstring.split()):
            offences.append(f'{where(path, 1)}: {lines} lines and no "{LONG_MODULE_REASON} ..."'
                            ' in its docstring')
    print('\n'.join(offences))
    assert not offences, 'long modules without a stated reason:\n' + '\n'.join(offences)


def test_the_checks_see_violations():
    # The parsing itself, on a made-up module of the core: relative and absolute imports of
    # layers above, and a lazy rclpy import inside a function.
    source = ('from ..nodes import planner\nfrom . import kinematics\n'
              'from snake_path_follower.tools.bench import main\n'
              'def f():\n    import rclpy\n')
    names = [name for _, name in imports_in(PACKAGE + '.core.probe', source)]
    assert names == [PACKAGE + '.nodes.planner', PACKAGE + '.core.kinematics',
                     PACKAGE + '.tools.bench', 'rclpy']
    assert layer_of(internal_target(names[0])) == 'nodes'
    assert internal_target(PACKAGE + '.tools.bench.main') == PACKAGE + '.tools.bench'
    assert is_ros('rclpy') and is_ros('nav_msgs.msg') and is_ros('std_srvs.srv')
    assert not is_ros('numpy') and not is_ros('canopen') and not is_ros('rosbags')
