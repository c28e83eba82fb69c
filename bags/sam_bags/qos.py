"""QoS profiles as rosbag2 stores them (metadata version 9), without rclpy.

A profile is a plain dict in rosbag2's key order::

    {'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile',
     'deadline': {'sec': 9223372036, 'nsec': 854775807}, 'lifespan': {...}, 'liveliness': 'automatic',
     'liveliness_lease_duration': {...}, 'avoid_ros_namespace_conventions': False}

In ``metadata.yaml`` (version 9) ``offered_qos_profiles`` is a YAML sequence of these; in the
MCAP channel metadata it is the same sequence serialised as one YAML string.
"""

from __future__ import annotations

from typing import Any

import yaml

#: rmw's "infinite" duration (RMW_DURATION_INFINITE), as rosbag2 writes it.
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
UNSPECIFIED = {'sec': 0, 'nsec': 0}

QosDict = dict[str, Any]


def duration_dict(ns: int) -> dict[str, int]:
    """{sec, nsec} of a duration in nanoseconds (rmw infinite stays infinite)."""
    if ns >= 9223372036854775807:
        return dict(INFINITE)
    return {'sec': int(ns // 1_000_000_000), 'nsec': int(ns % 1_000_000_000)}


def duration_ns(d: dict[str, int]) -> int:
    return int(d.get('sec', 0)) * 1_000_000_000 + int(d.get('nsec', 0))


def profile(*, history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
            durability: str = 'volatile', deadline_ns: int = 0, lifespan_ns: int = 0,
            liveliness: str = 'automatic', lease_ns: int = 0, avoid_ros_namespace_conventions: bool = False) -> QosDict:
    """A QoS profile dict (durations in ns; 0 = unspecified, 2**63-1 = infinite)."""
    return {'history': history, 'depth': int(depth), 'reliability': reliability, 'durability': durability,
            'deadline': duration_dict(deadline_ns), 'lifespan': duration_dict(lifespan_ns),
            'liveliness': liveliness, 'liveliness_lease_duration': duration_dict(lease_ns),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


def dump_profiles(profiles: list[QosDict]) -> str:
    """The YAML string rosbag2 puts in the channel metadata ``offered_qos_profiles``."""
    if not profiles:
        return ''
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip('\n')


def load_profiles(value: str | list | None) -> list[QosDict]:
    """Parse ``offered_qos_profiles`` from a channel (string) or metadata.yaml (string or list)."""
    if value is None or value == '':
        return []
    data = yaml.safe_load(value) if isinstance(value, str) else value
    if not isinstance(data, list):
        return []
    return [d for d in data if isinstance(d, dict)]


def adapted_profile(offered: list[QosDict], *, depth: int) -> QosDict:
    """The QoS a recorder/player should use against publishers offering ``offered``.

    Like rosbag2's QoS adaptation: reliable only if every publisher is reliable (a reliable
    reader does not match a best-effort writer), transient-local only if every publisher is;
    keep-last with a deep queue so bursts are not dropped.
    """
    rel = 'reliable' if offered and all(p.get('reliability') == 'reliable' for p in offered) else 'best_effort'
    dur = ('transient_local' if offered and all(p.get('durability') == 'transient_local' for p in offered)
           else 'volatile')
    return profile(depth=depth, reliability=rel, durability=dur)
