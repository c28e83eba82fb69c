"""Synthetic SAM bags with known content, for tests, benchmarks and the sample bags.

:func:`write_synthetic_run` writes the topics ``sam-analyze`` reads, generated from a known
platform trajectory: cable lengths are the rigging IK of x_p(t), so their FK must give x_p(t)
back; the admittance reference is x_p(t) plus a known offset; IMU and ground-truth tilts and
the EE error are known arrays. Messages are built by writing the values into a serialised
template (:func:`sam_bags.cdr.encode_rows`), so a 10-minute 1 kHz bag is quick to make.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .writer import BagWriter, TopicSpec
from .cdr import Layout, _Walker, compile_layout, encode_rows
from .msgdefs import message_definition, typestore_from_definition
from .qos import profile


def serialize(msg: Any) -> bytes:
    """CDR bytes of a generated message (rclpy), exactly as a subscription receives them.

    ``rclpy.serialization.serialize_message`` returns a buffer padded to the worst-case
    alignment with uninitialised bytes; on the wire the message is padded with zeros to a
    multiple of 4 bytes only (what a raw subscription hands over, and what rosbags expects).
    """
    from rclpy.serialization import serialize_message

    raw = bytes(serialize_message(msg))
    msgtype = msg.__class__.__module__.split('.')[0] + '/msg/' + msg.__class__.__name__
    w = _Walker(_store(msgtype), raw)
    w.message(msgtype, '')
    return raw[:w.pos] + bytes(-w.pos % 4)


@lru_cache(maxsize=64)
def _store(msgtype: str) -> Any:
    return typestore_from_definition(msgtype, message_definition(msgtype).text)


def template_layout(msg: Any) -> tuple[str, Layout]:
    msgtype = msg.__class__.__module__.split('.')[0] + '/msg/' + msg.__class__.__name__
    return msgtype, compile_layout(_store(msgtype), msgtype, serialize(msg))


def stamp_values(t_ns: np.ndarray) -> dict[str, np.ndarray]:
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    return {'header.stamp.sec': sec.astype(np.int32), 'header.stamp.nanosec': nsec.astype(np.uint32)}


@dataclass
class SyntheticTruth:
    """The known signals a synthetic bag was generated from (times in s from the start)."""

    t: np.ndarray  #: (n,) sample times [s]
    x_p: np.ndarray  #: (n, 3) platform trajectory [m]
    lengths: np.ndarray  #: (n, 3) IK cable lengths [m]
    x_ref: np.ndarray  #: (n, 3) admittance reference [m]
    q_arm: np.ndarray  #: (n, 7) [rad]
    tilt: np.ndarray  #: (n,) IMU tilt [rad]
    tilt_gt: np.ndarray  #: (n,) ground-truth tilt [rad]
    ee_error: np.ndarray  #: (n, 6)
    counts: dict[str, int] = field(default_factory=dict)


def write_synthetic_run(path: Path, *, duration_s: float = 10.0, rate_hz: float = 1000.0, compression: str = 'zstd',
                        ref_offset: tuple[float, float, float] = (0.002, -0.001, 0.0005), seed: int = 0,
                        start_ns: int = 1_700_000_000_000_000_000, amplitude_m: float = 0.05,
                        topics: tuple[str, ...] = ('winch', 'reference', 'arm', 'imu', 'wbc', 'ground_truth'),
                        latency_ns: int = 200_000, sim_time_topics: tuple[str, ...] = ()) -> SyntheticTruth:
    """Write a synthetic run to the bag directory ``path`` and return the truth it encodes.

    Every topic is sampled at ``rate_hz`` on the same time grid; the receive time (log time)
    is the header stamp plus ``latency_ns``. The topics in ``sim_time_topics`` (keys as in
    ``topics``) are stamped with sim time instead, from 1 ms at the first sample, as a real-time
    simulator beside wall-clock nodes stamps them (their receive times stay on the wall clock).
    """
    from builtin_interfaces.msg import Time  # noqa: F401 - makes sure the generated messages import
    from sensor_msgs.msg import Imu, JointState

    from sam_description import Rigging, load_config
    from sam_msgs.msg import PlatformReference, SimGroundTruth, WbcState

    cfg = load_config()
    rig = Rigging.from_config(cfg)
    rng = np.random.default_rng(seed)
    n = round(duration_s * rate_hz)
    t = np.arange(n) / rate_hz
    t_ns = start_ns + np.round(t * 1e9).astype(np.int64)
    w = 2 * np.pi * np.array([0.11, 0.07, 0.05])
    phase = rng.uniform(0, 2 * np.pi, 3)
    x_p = cfg.platform.nominal_position + amplitude_m * np.array([1.0, 0.8, 0.3]) * np.sin(w * t[:, None] + phase)
    lengths = rig.ik(x_p).lengths
    x_ref = x_p + np.asarray(ref_offset)
    q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0])
    q_arm = q0 + 0.3 * np.sin(2 * np.pi * 0.08 * t[:, None] + np.arange(7))
    tilt = np.deg2rad(2.0) * np.abs(np.sin(2 * np.pi * 0.1 * t))
    tilt_gt = tilt * 1.05
    ee_error = 0.004 * np.sin(2 * np.pi * 0.2 * t[:, None] + np.arange(6))
    truth = SyntheticTruth(t, x_p, lengths, x_ref, q_arm, tilt, tilt_gt, ee_error)

    gens: dict[str, tuple[str, Any, dict[str, np.ndarray]]] = {}
    st_wall = stamp_values(t_ns)
    st_sim = stamp_values(1_000_000 + np.round(t * 1e9).astype(np.int64))
    if 'winch' in topics:
        st = st_sim if 'winch' in sim_time_topics else st_wall
        msg = JointState(name=['winch_1', 'winch_2', 'winch_3'], position=[0.9] * 3, velocity=[0.0] * 3,
                         effort=[0.0] * 3)
        msg.header.frame_id = 'platform'
        gens['/sam/winch/joint_states'] = ('winch', msg, {**st, 'position': lengths})
    if 'reference' in topics:
        st = st_sim if 'reference' in sim_time_topics else st_wall
        msg = PlatformReference()
        msg.header.frame_id = 'hook'
        gens['/sam/platform/reference'] = ('reference', msg, {
            **st, 'position.x': x_ref[:, 0], 'position.y': x_ref[:, 1], 'position.z': x_ref[:, 2]})
    if 'arm' in topics:
        st = st_sim if 'arm' in sim_time_topics else st_wall
        msg = JointState(name=list(cfg.arm.joint_names), position=[0.0] * 7, velocity=[0.0] * 7, effort=[0.0] * 7)
        gens['/sam/arm/joint_states'] = ('arm', msg, {**st, 'position': q_arm})
    if 'imu' in topics:
        st = st_sim if 'imu' in sim_time_topics else st_wall
        msg = Imu()
        msg.header.frame_id = 'platform'
        gens['/sam/platform/imu'] = ('imu', msg, {
            **st, 'orientation.x': np.sin(tilt / 2), 'orientation.y': np.zeros(n), 'orientation.z': np.zeros(n),
            'orientation.w': np.cos(tilt / 2)})
    if 'wbc' in topics:
        st = st_sim if 'wbc' in sim_time_topics else st_wall
        msg = WbcState(tasks_enabled=['ee_pose', 'com', 'elbow'])
        msg.header.frame_id = 'hook'
        ee = x_p + np.array([0.0, 0.0, -0.6])
        gens['/sam/wbc/state'] = ('wbc', msg, {
            **st, 'ee_pose.position.x': ee[:, 0] + ee_error[:, 0], 'ee_pose.position.y': ee[:, 1] + ee_error[:, 1],
            'ee_pose.position.z': ee[:, 2] + ee_error[:, 2], 'ee_target.position.x': ee[:, 0],
            'ee_target.position.y': ee[:, 1], 'ee_target.position.z': ee[:, 2], 'ee_error': ee_error})
    if 'ground_truth' in topics:
        st = st_sim if 'ground_truth' in sim_time_topics else st_wall
        msg = SimGroundTruth()
        msg.header.frame_id = 'world'
        gens['/sam/sim/ground_truth'] = ('ground_truth', msg, {
            **st, 'platform_tilt': tilt_gt, 'com_offset_hook.x': 0.01 * np.sin(t), 'com_offset_hook.y': np.zeros(n),
            'com_offset_hook.z': np.full(n, -1.0)})

    payloads = []
    with BagWriter(path, compression=compression, custom_data={'generator': 'sam_bags.synthetic'}) as writer:
        for topic, (_key, msg, values) in gens.items():
            msgtype, layout = template_layout(msg)
            writer.add_topic(TopicSpec(topic, msgtype, message_definition(msgtype),
                                       (profile(history='unknown', depth=0),)))
            payloads.append(encode_rows(layout, n, values))
        log = t_ns + latency_ns
        k = len(payloads)
        # interleave the topics sample by sample, like a recorder sees them
        write = writer.write
        rows = [p.tobytes() for p in payloads]
        sizes = [p.shape[1] for p in payloads]
        for i in range(n):
            li = int(log[i])
            for j in range(k):
                s = sizes[j]
                write(j, li, rows[j][i * s:(i + 1) * s])
        truth.counts = {topic: n for topic in gens}
    return truth


def write_joint_state_bag(path: Path, lengths: np.ndarray, q_arm: np.ndarray, *, rate_hz: float = 10.0,
                          start_ns: int = 1_700_000_000_000_000_000) -> None:
    """A bag of winch and arm joint states (sensor_msgs/JointState, serialised by rclpy), one of each
    per sample at ``rate_hz``, stamped and received at the same time: the given values as they are
    (NaN, Inf or impossible lengths included), for the readers' rejection rules."""
    from sensor_msgs.msg import JointState

    from sam_description import load_config

    from .run_data import TOPICS

    names = list(load_config().arm.joint_names)
    spec = ('sensor_msgs/msg/JointState', message_definition('sensor_msgs/msg/JointState'))
    with BagWriter(path, compression='none') as w:
        tw = w.add_topic(TopicSpec(TOPICS['winch'], *spec))
        ta = w.add_topic(TopicSpec(TOPICS['arm'], *spec))
        for i, (l, qa) in enumerate(zip(lengths, q_arm, strict=True)):
            t_ns = start_ns + round(i / rate_hz * 1e9)
            msg = JointState(name=['winch_1', 'winch_2', 'winch_3'], position=[float(v) for v in l])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
            w.write(tw, t_ns, serialize(msg))
            arm = JointState(name=names, position=[float(v) for v in qa])
            arm.header.stamp = msg.header.stamp
            w.write(ta, t_ns, serialize(arm))
