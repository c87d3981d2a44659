"""The numerical core imports numpy, scipy, shapely and osqp only: never rclpy."""

import subprocess
import sys


def test_core_and_world_do_not_load_rclpy():
    code = ("import sys; import coverage_controller.core, coverage_controller.tools.headless, sim_agents.world; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosbags', 'mcap', 'matplotlib')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
