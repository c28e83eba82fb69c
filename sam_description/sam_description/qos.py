"""The QoS every node of the stack publishes its data topics with.

Reliable, keep-last :data:`PUBLISH_DEPTH`, volatile. The depth is the writer's history: what DDS
can still repair for a subscriber that was not scheduled for a while. A recorder (normally
scheduled beside a real-time loop, on a loaded machine) is late in bursts; once a writer's
history has moved past a sample that subscriber has not acknowledged, the sample is lost to it
(DDS reports it as a lost sample). :data:`PUBLISH_DEPTH` covers 2 s at 500 Hz, 1 s at 1 kHz.

What a subscriber receives is its own choice: keep-last 1 for the newest state only, best
effort, a deep queue. A reliable publisher matches every one of them (a best-effort publisher
matches no reliable subscriber), and a deep history costs memory, not CPU, while every
subscriber keeps up.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: the publishers' history [messages]
PUBLISH_DEPTH = 1000

PUBLISH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISH_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
