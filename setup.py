"""ament_python build script for foci_ros (colcon build installs into install/)."""

from glob import glob

from setuptools import setup

PACKAGE_NAME = 'foci_ros'

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=[PACKAGE_NAME, PACKAGE_NAME + '.ros', PACKAGE_NAME + '.tools'],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', sorted(glob('config/*.yaml') + glob('config/*.rviz'))),
        ('share/' + PACKAGE_NAME + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='foci_ros maintainers',
    maintainer_email='foci_ros@example.com',
    description='FOCI orientation-aware trajectory planning on 3D Gaussian Splats (ROS 2).',
    license='MIT',
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={
        'console_scripts': [
            'planner = foci_ros.ros.planner_node:main',
            'foci = foci_ros.tools.cli:main',
        ],
    },
)
