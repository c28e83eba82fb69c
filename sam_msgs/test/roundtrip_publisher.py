"""Publisher half of test_roundtrip: fills every field of each sam_msgs type and publishes it.

Run as ``python roundtrip_publisher.py TYPE...``; prints one JSON line per message sent and keeps
the publishers alive until it reads ``done`` on stdin. Also imported by the test for ``to_dict``.
"""

from __future__ import annotations

import json
import sys
import time


def to_dict(msg):
    """Message -> plain dict (rosidl_runtime_py is not on PyPI, so a minimal recursive version)."""
    out = {}
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, 'get_fields_and_field_types'):
            out[name] = to_dict(v)
        elif isinstance(v, (list, tuple)) and v and hasattr(v[0], 'get_fields_and_field_types'):
            out[name] = [to_dict(x) for x in v]
        elif hasattr(v, 'tolist'):
            out[name] = v.tolist()
        else:
            out[name] = list(v) if isinstance(v, (list, tuple)) else v
    return out


def fill(msg):
    """Set every primitive field to a non-default value (nested messages recursively)."""
    from sam_msgs.msg import DriveStatus

    for name, typ in msg.get_fields_and_field_types().items():
        if typ.startswith('double['):
            setattr(msg, name, [0.5 + i for i in range(int(typ[7:-1]))])
        elif typ == 'sequence<double>':
            setattr(msg, name, [0.25, 1.5, 2.75])
        elif typ == 'sequence<string>':
            setattr(msg, name, ['ee_pose', 'com'])
        elif typ == 'double':
            setattr(msg, name, 0.125)
        elif typ in ('uint8', 'uint16', 'int32'):
            setattr(msg, name, 7)
        elif typ == 'string':
            setattr(msg, name, 'text_' + name)
        elif typ == 'boolean':
            setattr(msg, name, True)
        elif typ == 'sequence<sam_msgs/DriveStatus>':
            setattr(msg, name, [fill(DriveStatus()), fill(DriveStatus())])
            getattr(msg, name)[1].node_id = 3
        elif '/' in typ:
            sub = getattr(msg, name)
            for f, ft in sub.get_fields_and_field_types().items():
                if ft == 'double':
                    setattr(sub, f, -0.9 if f in ('x',) else 0.5)
    if hasattr(msg, 'header'):
        msg.header.frame_id = 'hook'
        msg.header.stamp.sec = 12
    return msg


def main(types: list[str]) -> None:
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    import sam_msgs.msg as M

    rclpy.init()
    node = rclpy.create_node('roundtrip_pub')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = []
    for t in types:
        msg = fill(getattr(M, t)())
        pub = node.create_publisher(getattr(M, t), 'roundtrip/' + t, qos)
        pub.publish(msg)
        pubs.append(pub)
        print(json.dumps({'type': t, 'msg': to_dict(msg)}), flush=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and sys.stdin.readline().strip() != 'done':
        pass
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv[1:])
