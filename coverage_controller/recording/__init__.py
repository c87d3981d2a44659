"""Runs as bags: a headless run written to the bag a live run records, and a bag read back as a run.

* :mod:`.parameters`: the controller's recorded parameters -> :class:`ControllerSetup`;
* :mod:`.writer`: :class:`HeadlessBagWriter`, a headless run's bag, step by step;
* :mod:`.reader`: :func:`read_recorded`, a bag's control steps and their inputs;
* :mod:`.rundata`: :func:`run_from_bag`, a bag as the :class:`~coverage_controller.results.RunData` of the
  figures and metrics.

Storage itself (rosbag2 metadata, MCAP files, validation, recovery) is
:mod:`coverage_controller.bag`; the topic names and the bag's metadata keys
are :mod:`coverage_controller.interface.names`.
"""

from .parameters import ControllerSetup, controller_parameters, headless_controller_parameters
from .reader import RecordedRun, RecordedStep, read_recorded
from .rundata import run_from_bag
from .writer import HeadlessBagWriter

__all__ = ["ControllerSetup", "HeadlessBagWriter", "RecordedRun", "RecordedStep", "controller_parameters",
           "headless_controller_parameters", "read_recorded", "run_from_bag"]
