"""The workspace builds with colcon into a ROS-style install tree.

Builds both packages of the repo (the root ament_python package
coverage_controller and the interfaces package coverage_interfaces in msg_defs/)
with colcon into a temporary merge-install prefix, the way a Jazzy workspace
would, and checks the layout that `ros2 run` / `ros2 launch` / ament_index rely
on. The console-script modules need not exist: only the files are checked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from glob import glob
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
VENV_PREFIX = Path(sys.prefix)
PKG = 'coverage_controller'
EXECUTABLES = ['controller', 'sim_agents', 'recorder', 'covctl']
# lib/python3.X/site-packages, relative to a prefix
SITE = Path(sysconfig.get_path('purelib', vars={'base': '.', 'platbase': '.'}))


def _source_data_files() -> list[tuple[str, str]]:
    """(source file, expected install path) for the data files the tree has now."""
    pairs = []
    for pattern, dest in (('launch/*.launch.py', 'launch'), ('launch/*.launch.xml', 'launch'),
                          ('config/*.yaml', 'config'), ('config/*.xml', 'config')):
        for src in sorted(glob(pattern, root_dir=REPO)):
            pairs.append((src, f'share/{PKG}/{dest}/{Path(src).name}'))
    for src in sorted(glob(f'{PKG}/scenarios/*.yaml', root_dir=REPO)):
        pairs.append((src, str(SITE / src)))
    return pairs


def _colcon_env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    for name in ('COLCON_PREFIX_PATH', 'COLCON_DEFAULTS_FILE', 'PYTHONPATH'):
        env.pop(name, None)
    env['PATH'] = f'{VENV_PREFIX / "bin"}{os.pathsep}{env.get("PATH", "")}'
    env['AMENT_PREFIX_PATH'] = str(VENV_PREFIX)   # the underlay: the ROS wheels in the venv
    env['CMAKE_PREFIX_PATH'] = str(VENV_PREFIX)
    env['COLCON_HOME'] = str(tmp / 'colcon_home')  # ignore ~/.colcon
    return env


@pytest.fixture(scope='module')
def install(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp('colcon_ws')
    colcon = VENV_PREFIX / 'bin' / 'colcon'
    assert colcon.is_file(), f'{colcon} missing: run scripts/setup_env.sh'
    env = _colcon_env(tmp)

    listed = subprocess.run(
        [str(colcon), '--log-base', str(tmp / 'log'), 'list', '--names-only',
         '--base-paths', str(REPO), str(REPO / 'msg_defs')],
        check=False, cwd=tmp, env=env, capture_output=True, text=True, timeout=120)
    assert listed.returncode == 0, listed.stderr
    assert sorted(listed.stdout.split()) == ['coverage_controller', 'coverage_interfaces']

    cmd = [str(colcon), '--log-base', str(tmp / 'log'), 'build',
           '--base-paths', str(REPO), str(REPO / 'msg_defs'),
           '--build-base', str(tmp / 'build'),
           '--install-base', str(tmp / 'install'), '--merge-install',
           '--cmake-args', '-DBUILD_TESTING=OFF', f'-DPython3_EXECUTABLE={sys.executable}']
    proc = subprocess.run(cmd, check=False, cwd=tmp, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, (
        f'colcon build failed ({proc.returncode}); logs in {tmp / "log"}\n'
        + proc.stdout[-4000:] + proc.stderr[-4000:])
    return tmp / 'install'


def _run_in_install(install: Path, code: str) -> subprocess.CompletedProcess:
    """Run python code with the install tree first on every search path."""
    env = dict(os.environ)
    env['PYTHONPATH'] = str(install / SITE)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(install), str(VENV_PREFIX)])
    # This process was started by the ros-wheels-bootstrapper with the venv's
    # library dirs on LD_LIBRARY_PATH; put the install tree's lib/ first and keep
    # the bootstrapper from re-executing the child (it would reorder the path).
    env['LD_LIBRARY_PATH'] = os.pathsep.join(
        [str(install / 'lib')] + [p for p in env.get('LD_LIBRARY_PATH', '').split(os.pathsep) if p])
    env['_ROS_WHEELS_BOOTSTRAP_COMPLETE'] = '1'
    return subprocess.run([sys.executable, '-c', code], check=False, cwd=install, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('name', EXECUTABLES)
def test_console_scripts_installed_for_ros2_run(install, name):
    exe = install / 'lib' / PKG / name
    assert exe.is_file(), f'{exe} missing'
    assert os.access(exe, os.X_OK), f'{exe} not executable'


def test_package_marker_and_manifest(install):
    assert (install / 'share/ament_index/resource_index/packages' / PKG).is_file()
    assert (install / 'share' / PKG / 'package.xml').is_file()
    assert (install / 'share/ament_index/resource_index/packages/coverage_interfaces').is_file()


@pytest.mark.parametrize('src,dest', _source_data_files(), ids=lambda v: str(v))
def test_data_files_installed(install, src, dest):
    assert (install / dest).is_file(), f'{src} not installed as {dest}'


def test_interfaces_import_from_install_tree(install):
    proc = _run_in_install(install, '''
import json
import coverage_interfaces
from coverage_interfaces.msg import CoverageStatus, Detection
from rclpy.type_support import check_for_type_support
check_for_type_support(Detection)
check_for_type_support(CoverageStatus)
print(coverage_interfaces.__file__)
maps = open('/proc/self/maps').read().split()
print(json.dumps(sorted({p for p in maps if 'libcoverage_interfaces__' in p})))
''')
    assert proc.returncode == 0, proc.stderr
    module_file, libs = proc.stdout.strip().splitlines()[-2:]
    assert Path(module_file).is_relative_to(install), module_file
    libs = json.loads(libs)
    assert libs, 'no coverage_interfaces library was loaded'
    assert all(Path(p).is_relative_to(install) for p in libs), libs


def test_ament_index_finds_package_in_install_tree(install):
    proc = _run_in_install(install, '''
from ament_index_python.packages import get_package_prefix
print(get_package_prefix('coverage_controller'))
print(get_package_prefix('coverage_interfaces'))
''')
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [str(install), str(install)]


def test_installed_dds_env_finds_installed_profile(install):
    proc = _run_in_install(install, '''
from coverage_controller.interface import dds as dds_env
print(dds_env.__file__)
print(dds_env.graph_env(7, base={})['FASTRTPS_DEFAULT_PROFILES_FILE'])
''')
    assert proc.returncode == 0, proc.stderr
    module_file, profile = proc.stdout.split()[-2:]
    assert Path(module_file).is_relative_to(install)
    assert Path(profile) == install / 'share' / PKG / 'config' / 'fastdds_localhost.xml'
