"""cli.detach_time_source: a node on use_sim_time that takes /clock itself stops rclpy's own /clock
subscription (one executor wake-up per simulation step), and keeps its parameter."""

from __future__ import annotations

import pytest

from sam_node.cli import detach_time_source

pytestmark = pytest.mark.ros


def _clock_subscriptions(node) -> list[str]:
    return [s.topic_name for s in node.subscriptions if s.topic_name == '/clock']


def test_detaching_removes_the_time_sources_clock_subscription(ros_context):
    import rclpy
    from rclpy.parameter import Parameter

    node = rclpy.create_node('detach_probe', context=ros_context,
                             parameter_overrides=[Parameter('use_sim_time', value=True)])
    try:
        assert _clock_subscriptions(node) == ['/clock']  # rclpy's time source
        assert detach_time_source(node) is True
        assert _clock_subscriptions(node) == []
        assert node.get_parameter('use_sim_time').value is True
    finally:
        node.destroy_node()


def test_a_node_without_a_time_source_is_left_alone():
    class Bare:
        pass

    assert detach_time_source(Bare()) is False
