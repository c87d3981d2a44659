"""Environment for child processes that join one local ROS 2 graph.

``graph_env(domain_id)`` returns the environment with which the controller, the
simulated agents, the recorder and the tests start each other, so that they all
discover each other quickly, on this machine only, in their own domain:

* ``ROS_DOMAIN_ID``: the graph's domain (0..232 with Fast DDS' default ports);
  distinct domains keep concurrent runs (parallel tests) apart.
* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: discovery by unicast to
  127.0.0.1 only (no multicast, no other host).
* ``RMW_IMPLEMENTATION=rmw_fastrtps_cpp`` and ``FASTRTPS_DEFAULT_PROFILES_FILE``
  pointing at ``config/fastdds_localhost.xml``: loopback UDP + shared memory,
  and frequent participant announcements, so that a process matches its peers
  within a few hundred milliseconds instead of 2-3 s at worst (see the profile).
* ``AMENT_PREFIX_PATH``: the interpreter's prefix (where the ROS wheels and the
  coverage_interfaces build live) prepended, for ament_index look-ups.

Pure Python, no ROS import: safe to use from a launcher or a test before rclpy
is loaded.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from contextlib import suppress
from pathlib import Path

PROFILE_NAME = 'fastdds_localhost.xml'
PACKAGE_NAME = 'coverage_controller'
MAX_DOMAIN_ID = 232  # highest domain whose ports fit Fast DDS' default port mapping

# Variables that would override or contradict what graph_env sets.
_DROP = (
    'ROS_LOCALHOST_ONLY',            # deprecated since Iron; warns next to the range
    'ROS_DISCOVERY_SERVER',          # would switch Fast DDS to client/server discovery
    'ROS_STATIC_PEERS',              # other hosts: this graph stays on 127.0.0.1
    'FASTDDS_ENVIRONMENT_FILE',
    'RMW_FASTRTPS_USE_QOS_FROM_XML',
)


def package_file(relative: str) -> Path:
    """Path of a data file of the package (``config/params.yaml``, ...), from the source tree or an install tree.

    Looked for, in order: ``<repo>/<relative>`` next to this package (source tree),
    ``share/coverage_controller/<relative>`` via ament_index (installed with
    colcon, AMENT_PREFIX_PATH set), and the share dir of the install prefix
    this module lives in (installed, AMENT_PREFIX_PATH not set).

    Raises
    ------
    FileNotFoundError
        Nowhere to be found (the message lists where it looked).
    """
    here = Path(__file__).resolve().parent
    candidates = [here.parents[1] / relative]
    # No ament_index_python, no AMENT_PREFIX_PATH (OSError), or the package is
    # not in the index (PackageNotFoundError, a KeyError): skip this candidate.
    with suppress(ImportError, LookupError, OSError):
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE_NAME, print_warning=False)) / relative)
    # <prefix>/lib/pythonX.Y/site-packages/coverage_controller/interface/dds.py
    if len(here.parents) >= 5:
        candidates.append(here.parents[4] / 'share' / PACKAGE_NAME / relative)
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(
        f'{Path(relative).name} of {PACKAGE_NAME} not found; looked in: '
        + ', '.join(str(p) for p in candidates))


def fastdds_profile_path() -> Path:
    """Path of the Fast DDS profile (:func:`package_file` ``config/fastdds_localhost.xml``)."""
    return package_file(f'config/{PROFILE_NAME}')


def _prepend_path(value: str | None, entry: str) -> str:
    parts = [p for p in (value or '').split(os.pathsep) if p and p != entry]
    return os.pathsep.join([entry, *parts])


def graph_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Return an environment for a child process in the local graph ``domain_id``.

    ``base`` is the environment to start from (default: ``os.environ``); it is
    not modified. The result is a new dict for ``subprocess`` ``env=``.
    """
    if isinstance(domain_id, bool) or not isinstance(domain_id, int):
        raise TypeError(f'domain_id must be an int, not {type(domain_id).__name__}')
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f'domain_id must be in 0..{MAX_DOMAIN_ID}, got {domain_id}')

    env = dict(os.environ if base is None else base)
    for name in _DROP:
        env.pop(name, None)

    profile = str(fastdds_profile_path())
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile   # Fast DDS 2.x (Jazzy)
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = profile    # Fast DDS 3.x (later distros)

    # The ROS wheels and coverage_interfaces are installed into sys.prefix (the
    # venv). Nothing needs AMENT_PREFIX_PATH to publish or subscribe, but
    # ament_index look-ups (share dirs, rmw resources) do.
    prefix = sys.prefix
    if os.path.isdir(os.path.join(prefix, 'share', 'ament_index')):
        env['AMENT_PREFIX_PATH'] = _prepend_path(env.get('AMENT_PREFIX_PATH'), prefix)

    # The ros-wheels-bootstrapper .pth sets LD_LIBRARY_PATH and re-executes the
    # interpreter once, unless its guard variable says that was done. A base
    # that kept the guard but lost the library path would leave the child
    # unable to load the ROS libraries: drop the guard so the child redoes it.
    lib_dir = os.path.join(prefix, 'lib')
    if env.get('_ROS_WHEELS_BOOTSTRAP_COMPLETE') and \
            lib_dir not in env.get('LD_LIBRARY_PATH', '').split(os.pathsep):
        env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE')
    return env
