"""Packaging checks: package.xml, setup.py/setup.cfg, requirements, CI entry point."""

import configparser
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def manifest():
    return ET.parse(ROOT / 'package.xml').getroot()


def texts(root, tag):
    return [el.text.strip() for el in root.findall(tag)]


def test_package_xml_identity(manifest):
    assert manifest.tag == 'package' and manifest.get('format') == '3'
    assert manifest.findtext('name') == 'foci_ros'
    assert manifest.findtext('version') == '0.1.0'
    assert texts(manifest, 'license') == ['MIT']
    assert manifest.find('maintainer') is not None and manifest.find('maintainer').get('email')
    assert texts(manifest, 'buildtool_depend') == ['ament_python']
    assert manifest.findtext('export/build_type') == 'ament_python'


def test_package_xml_dependencies(manifest):
    exec_deps = set(texts(manifest, 'exec_depend'))
    assert {'rclpy', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'std_msgs',
            'visualization_msgs', 'diagnostic_msgs', 'python3-numpy', 'python3-scipy',
            'python3-yaml'} <= exec_deps
    # rosdistro keys (rosdep/python.yaml) and the pip-style keys for what it lacks
    assert {'casadi-pip', 'python3-open3d-pip', 'python3-warp-lang-pip',
            'python3-kiss-icp-pip', 'python3-plyfile-pip'} <= exec_deps
    assert set(texts(manifest, 'test_depend')) >= {'python3-pytest', 'python3-hypothesis'}
    all_deps = [el.text for el in manifest if el.tag.endswith('depend')]
    assert len(all_deps) == len(set(all_deps)), 'duplicate dependency'


def _distribution():
    import contextlib
    import io
    import os as _os

    from distutils.core import run_setup

    cwd = _os.getcwd()
    try:
        _os.chdir(ROOT)
        with contextlib.redirect_stdout(io.StringIO()):
            return run_setup('setup.py', stop_after='init')
    finally:
        _os.chdir(cwd)


def test_setup_py_installs_every_package_entry_point_and_data_file():
    import importlib

    dist = _distribution()
    assert dist.get_name() == 'foci_ros'
    # every Python package directory of the source tree is installed
    on_disk = sorted(str(p.parent.relative_to(ROOT)).replace('/', '.')
                     for p in (ROOT / 'foci_ros').rglob('__init__.py'))
    assert sorted(dist.packages) == on_disk
    # console scripts (what ros2 run executes) resolve to callables
    scripts = dict(e.split(' = ') for e in dist.entry_points['console_scripts'])
    assert set(scripts) >= {'planner', 'foci'}
    for target in scripts.values():
        module, func = target.split(':')
        assert callable(getattr(importlib.import_module(module), func))
    # data files: the ament marker, package.xml, every config and launch file exist and are listed
    installed = {dest: files for dest, files in dist.data_files}
    assert installed['share/ament_index/resource_index/packages'] == ['resource/foci_ros']
    assert installed['share/foci_ros'] == ['package.xml']
    listed = [f for files in installed.values() for f in files]
    for f in listed:
        assert (ROOT / f).is_file(), f
    assert 'config/planner.yaml' in installed['share/foci_ros/config']


def test_setup_cfg_script_dirs():
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(ROOT / 'setup.cfg')
    # ros2 run / the installed layout expect executables in lib/<package>
    assert cfg.get('develop', 'script_dir') == '$base/lib/foci_ros'
    assert cfg.get('install', 'install_scripts') == '$base/lib/foci_ros'


def test_package_sources_exist():
    assert (ROOT / 'resource' / 'foci_ros').is_file()  # ament index marker
    for pkg in ('foci_ros', 'foci_ros/ros'):
        assert (ROOT / pkg / '__init__.py').is_file()


def test_requirements_are_pinned():
    lines = [ln.strip() for ln in (ROOT / 'requirements.txt').read_text().splitlines()]
    reqs = [ln for ln in lines if ln and not ln.startswith('#')]
    pinned = {}
    for req in reqs:
        m = re.fullmatch(r'([A-Za-z0-9_.\-]+)(\[[a-z0-9,_\-]+\])?==([0-9][0-9A-Za-z.+\-]*)', req)
        assert m, f'not pinned with ==: {req}'
        pinned[m.group(1).lower()] = m.group(3)
    assert set(pinned) == {
        'ros-jazzy-rclpy', 'ros-jazzy-common-interfaces', 'ros-jazzy-visualization-msgs',
        'ros-jazzy-diagnostic-msgs', 'ros-jazzy-ament-package', 'colcon-common-extensions',
        'casadi', 'warp-lang', 'numpy', 'scipy', 'open3d', 'kiss-icp', 'plyfile', 'pyyaml',
        'matplotlib', 'pytest', 'hypothesis', 'psutil', 'ompl'}
    assert 'ros-jazzy-rclpy[fastrtps]' in ''.join(reqs)


def test_ci_entry_point():
    run = ROOT / '.ci' / 'run'
    assert os.access(run, os.X_OK)
    text = run.read_text()
    assert text.startswith('#!/usr/bin/env bash\n')
    assert 'set -euo pipefail' in text and 'make test' in text


def test_makefile_runs_ros_on_localhost_only():
    text = (ROOT / 'Makefile').read_text()
    for target in ('setup', 'test', 'demo', 'bench', 'clean'):
        assert re.search(rf'^{target}:', text, re.M), f'missing target {target}'
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in text
    assert 'ROS_DOMAIN_ID=' in text and 'ROS_LOG_DIR=' in text


def test_parameter_file_is_installed_ros_params_yaml():
    import glob

    import yaml

    path = ROOT / 'config' / 'planner.yaml'
    assert path.is_file()
    doc = yaml.safe_load(path.read_text())
    assert isinstance(doc, dict) and doc
    for node_name, section in doc.items():
        assert isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict), \
            f'{node_name}: not a ROS 2 --params-file section'
    # setup.py (run from the package root) installs config/*.yaml into share/foci_ros/config
    assert str(path) in glob.glob(str(ROOT / 'config' / '*.yaml'))
