"""Recording runs to rosbag2 bags with MCAP storage (the offline half).

Write with :class:`BagWriter` (typed messages or raw CDR bytes, plus the
scenario and parameters as MCAP metadata/attachments), read with
:class:`BagReader`, repair a killed recording with :func:`recover`, check a
bag with :func:`validate`, and summarise it like ``ros2 bag info`` with
:func:`info` / :func:`format_info`.  Types come from :func:`typestore`
(ROS 2 Jazzy plus ``coverage_interfaces``, parsed from the ``.msg`` files;
no rclpy needed).
"""

from ..interface.types import typestore
from .errors import BagError, BagFormatError, BagNotFoundError
from .info import format_info, info
from .reader import BagReader
from .recover import recover
from .validate import validate
from .writer import BagWriter, qos_profile

__all__ = [
    "BagError",
    "BagFormatError",
    "BagNotFoundError",
    "BagReader",
    "BagWriter",
    "format_info",
    "info",
    "qos_profile",
    "recover",
    "typestore",
    "validate",
]
