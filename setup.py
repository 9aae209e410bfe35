"""ament_python package cdpm_twin: `colcon build` installs every executable into
install/cdpm_twin/lib/cdpm_twin/<name>, where `ros2 run cdpm_twin <name>` looks."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'cdpm_twin'


def tree(folder):
    """data_files entries that install `folder` (recursively) under share/cdpm_twin."""
    entries = []
    for root, _dirs, files in os.walk(folder):
        paths = [os.path.join(root, f) for f in files]
        if paths:
            entries.append((os.path.join('share', PACKAGE, root), paths))
    return entries


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        *tree('params'),
        *tree('msg_docs'),
        *tree('bags'),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.xml')),
        ('share/' + PACKAGE + '/rviz', glob('rviz/*.rviz')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cdpm_twin developers',
    maintainer_email='cdpm-twin@example.org',
    description='Digital twin and safety gate of a cable-driven parallel manipulator',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'kinematics_node = cdpm_twin.nodes.kinematics_node:main',
            'safety_monitor = cdpm_twin.nodes.safety_monitor:main',
            'recorder = cdpm_twin.nodes.recorder:main',
            'replay = cdpm_twin.nodes.replay:main',
            'bringup = cdpm_twin.nodes.bringup:main',
            'twin_container = cdpm_twin.nodes.twin_container:main',
            'sim_robot = cdpm_twin.nodes.sim_robot:main',
            'winch_driver = cdpm_twin.nodes.winch_driver:main',
            'cdpm-twin = cdpm_twin.cli:main',
        ],
    },
)
