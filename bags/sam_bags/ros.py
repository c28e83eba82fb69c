"""The rclpy side shared by ``sam-record`` and ``sam-replay``: QoS conversion, message classes."""

from __future__ import annotations

import importlib
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from .errors import UnknownTypeError
from .msgdefs import normalize_type
from .qos import QosDict, duration_dict, duration_ns, profile

_INFINITE_NS = 9223372036854775807


def qos_to_dict(q: QoSProfile) -> QosDict:
    """rclpy QoSProfile (e.g. a publisher's offered QoS) -> rosbag2 profile dict."""
    def ns(d: Duration) -> int:
        return min(int(d.nanoseconds), _INFINITE_NS)

    return profile(history=q.history.name.lower(), depth=q.depth, reliability=q.reliability.name.lower(),
                   durability=q.durability.name.lower(), deadline_ns=ns(q.deadline), lifespan_ns=ns(q.lifespan),
                   liveliness=q.liveliness.name.lower(), lease_ns=ns(q.liveliness_lease_duration),
                   avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)


def qos_from_dict(d: QosDict, *, depth: int | None = None) -> QoSProfile:
    """rosbag2 profile dict -> rclpy QoSProfile (keep-last; ``depth`` overrides the stored one)."""
    def policy(enum: Any, key: str, default: Any) -> Any:
        name = str(d.get(key, '')).upper()
        return enum[name] if name in enum.__members__ else default

    def dur(key: str) -> Duration:
        v = d.get(key) or duration_dict(0)
        n = duration_ns(v)
        return Duration(nanoseconds=0 if n >= _INFINITE_NS or n == duration_ns(duration_dict(_INFINITE_NS)) else n)

    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth if depth is not None else d.get('depth', 10) or 10),
                   reliability=policy(ReliabilityPolicy, 'reliability', ReliabilityPolicy.RELIABLE),
                   durability=policy(DurabilityPolicy, 'durability', DurabilityPolicy.VOLATILE),
                   liveliness=policy(LivelinessPolicy, 'liveliness', LivelinessPolicy.AUTOMATIC))
    for key, attr in (('deadline', 'deadline'), ('lifespan', 'lifespan'),
                      ('liveliness_lease_duration', 'liveliness_lease_duration')):
        v = dur(key)
        if v.nanoseconds:
            setattr(q, attr, v)
    return q


def message_class(msgtype: str) -> type:
    """The generated Python class of ``pkg/msg/Type``; UnknownTypeError if it is not installed."""
    pkg, _, name = normalize_type(msgtype).split('/')
    try:
        mod = importlib.import_module(f'{pkg}.msg')
        return getattr(mod, name)
    except (ImportError, AttributeError) as exc:
        raise UnknownTypeError(msgtype, f'the Python package {pkg} (or its class {name}) is not installed; '
                                        'rclpy needs it to create a publisher/subscription for this type') from exc
