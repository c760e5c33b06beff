"""Build script: ament_python package with its executables under lib/snake_path_follower."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'snake_path_follower'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    # The simulated devices' EDS files: read by the package (the mock is built from them) and
    # installed under share/ for users who point a CANopen tool at them.
    package_data={PACKAGE + '.hardware': ['eds/*.eds']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml') + glob('config/*.rviz'))),
        ('share/' + PACKAGE + '/eds', sorted(glob(PACKAGE + '/hardware/eds/*.eds'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='snake_path_follower maintainers',
    maintainer_email='maintainers@snake-path-follower.dev',
    description='Joint-limited path following for cable-driven snake manipulators (ROS 2).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'planner = snake_path_follower.nodes.planner:main',
            'hardware_bridge = snake_path_follower.nodes.hardware_bridge:main',
            'mock_robot = snake_path_follower.nodes.mock_robot:main',
            'path_publisher = snake_path_follower.nodes.path_publisher:main',
            'demo = snake_path_follower.tools.demo:main',
            'reproduce = snake_path_follower.tools.reproduce:main',
            'bench = snake_path_follower.tools.bench:main',
        ],
    },
)
