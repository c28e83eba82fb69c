"""The TFMessage built here is ROS 2 Jazzy's tf2_msgs/msg/TFMessage: same type hash, same wire bytes.

A tf2 listener, RViz or Foxglove matches a topic by its type name and, in Jazzy, its type hash
(RIHS01, REP 2011: the hash of the type's structure, its nested types included). Equal hashes
mean a subscriber of the distribution's tf2_msgs takes our messages, and a bag of ours opens
with the distribution's type.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

#: tf2_msgs/msg/TFMessage of ROS 2 Jazzy, as a Jazzy install's share/tf2_msgs/msg/TFMessage.json
#: gives it (read from a public list of Jazzy type hashes whose std_msgs and geometry_msgs values
#: equal those of the Jazzy wheels installed here)
JAZZY_TFMESSAGE_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'

SHARE = Path(sys.prefix) / 'share' / 'tf2_msgs' / 'msg'


def test_the_installed_type_hash_is_jazzys() -> None:
    desc = json.loads((SHARE / 'TFMessage.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in desc['type_hashes']}
    assert hashes['tf2_msgs/msg/TFMessage'] == JAZZY_TFMESSAGE_HASH


def test_the_installed_message_matches_the_sources() -> None:
    src = Path(__file__).resolve().parent.parent / 'msg' / 'TFMessage.msg'
    assert (SHARE / 'TFMessage.msg').read_text() == src.read_text(), 'stale tf2_msgs: run make setup'


def test_one_field_of_transforms() -> None:
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {'transforms': 'sequence<geometry_msgs/TransformStamped>'}
    m = TFMessage(transforms=[TransformStamped(child_frame_id='a')])
    assert m.transforms[0].child_frame_id == 'a'


@pytest.mark.ros
def test_a_publisher_offers_the_jazzy_hash(ros_context) -> None:
    import rclpy
    from tf2_msgs.msg import TFMessage

    node = rclpy.create_node('tf2_msgs_hash_check', context=ros_context)
    try:
        node.create_publisher(TFMessage, 'tf_hash_check', 1)
        (info,) = node.get_publishers_info_by_topic('/tf_hash_check')
        assert info.topic_type == 'tf2_msgs/msg/TFMessage'
        assert str(info.topic_type_hash) == JAZZY_TFMESSAGE_HASH
    finally:
        node.destroy_node()
