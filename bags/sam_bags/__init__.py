"""SAM bag tools: rosbag2-layout MCAP record / replay / post-hoc analysis (docs/design.md §11).

The ROS-free core (``layout``, ``writer``, ``reader``, ``chunks``, ``recovery``, ``msgdefs``, ``qos``, ``cdr``,
``run_data``, ``coverage``, ``analysis``, ``report``, ``plots``) has no rclpy import; the command-line
tools around it are in :mod:`sam_bags.cli`.
"""

from .errors import (
    BagError,
    BagFormatError,
    BagNotClosedError,
    TopicNotFoundError,
    UnknownTypeError,
)

__all__ = ['BagError', 'BagFormatError', 'BagNotClosedError', 'TopicNotFoundError', 'UnknownTypeError']
