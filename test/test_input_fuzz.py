"""Structure-aware fuzz of every subscribed topic of the loop's nodes: no crash, nothing non-finite
out, nothing beyond the physics' bounds out (sam-wbc, sam-admittance, sam-sim and sam-winch-driver).

Each node runs in this process (real rclpy, a private context) and is fed through its own
subscriptions' callbacks, exactly as the executor calls them (the raw ones with CDR bytes, the
ones that take it with a ``MessageInfo`` whose publication sequence number grows as one writer's
does). The inputs are a valid message of each topic, mutated field by field by hypothesis
(:func:`mutated`): NaN, ±Inf, huge and zero floats, sequences too short, too long or empty, names
shuffled, duplicated or unknown, frames and stamps of any value, and finite nonsense that passes
a finiteness check. Interleaved with valid messages, so the node is running (not waiting for its
first input) when the nonsense comes.

A callback that raises is a failure (in its process it would end the node). Every message the
node publishes on a loop topic is checked: every float finite, efforts within the arm's torque
limits, references inside the platform workspace, cable lengths inside the cable range and
their rates inside the cable speed limit (sam.yaml). The winch driver commands emulated EPOS4
drives on a virtual CAN bus, moving on the wall clock: their own positions are held to the cable
range and speed limit after every input.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from sam_description import load_config
from sam_node.testing import wait_for

pytestmark = pytest.mark.ros
CFG = load_config()
ARM = list(CFG.arm.joint_names)
WINCHES = ['winch_1', 'winch_2', 'winch_3']

_INT_RANGES = {'int8': (-2**7, 2**7 - 1), 'uint8': (0, 2**8 - 1), 'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
               'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1), 'int64': (-2**63, 2**63 - 1),
               'uint64': (0, 2**64 - 1), 'byte': (0, 255), 'char': (0, 255), 'octet': (0, 255)}
_NASTY = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 1e6, -1e6, 5.0, -5.0, 1e-300]


def _floats(kind: str, like: float | None) -> st.SearchStrategy[float]:
    width = 32 if kind == 'float' else 64
    nasty = [v for v in _NASTY if width == 64 or abs(v) < 3e38 or math.isinf(v) or math.isnan(v)]
    options = [st.sampled_from(nasty), st.floats(allow_nan=True, allow_infinity=True, width=width)]
    if like is not None and math.isfinite(like):  # finite nonsense near the real value
        options.append(st.floats(like - 10.0, like + 10.0, width=width))
        options.append(st.just(float(like)))
    return st.one_of(options)


def _field(kind: str, value: Any, names: list[str]) -> st.SearchStrategy[Any]:
    """A strategy for one field of type ``kind`` (rosidl's type string) whose valid value is ``value``."""
    if kind in ('double', 'float'):
        return _floats(kind, float(value))
    if kind in _INT_RANGES:
        lo, hi = _INT_RANGES[kind]
        return st.one_of(st.just(value), st.integers(lo, hi))
    if kind == 'boolean':
        return st.booleans()
    if kind == 'string':
        return st.one_of(st.just(value), st.just(''), st.sampled_from(names or ['x']), st.text(max_size=12))
    if kind.startswith('sequence<') or kind.endswith(']'):
        inner = kind[len('sequence<'):-1] if kind.startswith('sequence<') else kind[:kind.index('[')]
        inner = inner.split(',')[0]
        items = list(value)
        fixed = None if kind.startswith('sequence<') else int(kind[kind.index('[') + 1:-1])
        if inner == 'string':
            seqs = st.one_of(st.just(items), st.permutations(items) if items else st.just(items),
                             st.lists(st.sampled_from(names + ['', 'bogus']), max_size=len(items) + 2))
            return seqs if fixed is None else st.just(items)
        if inner in ('double', 'float') or inner in _INT_RANGES:
            like = items[0] if items else 0.0
            elem = _floats(inner, float(like)) if inner in ('double', 'float') else _field(inner, like, names)
            if fixed is not None:
                return st.lists(elem, min_size=fixed, max_size=fixed)
            n = len(items)
            return st.one_of(st.just(items), st.lists(elem, min_size=n, max_size=n),
                             st.lists(elem, max_size=n + 3))
        # nested messages: kept, emptied, or each mutated
        if fixed is None:
            return st.one_of(st.just(items), st.just([]),
                             st.tuples(*[mutated(v, names) for v in items]).map(list) if items else st.just([]))
        return st.tuples(*[mutated(v, names) for v in items]).map(list)
    if '/' in kind:  # a nested message
        return mutated(value, names)
    msg = f'no strategy for field type {kind!r}'
    raise NotImplementedError(msg)


def mutated(template: Any, names: list[str] | None = None) -> st.SearchStrategy[Any]:
    """Copies of the message ``template`` with any of its fields replaced (module doc)."""
    fields = type(template).get_fields_and_field_types()
    names = list(names or [])

    @st.composite
    def build(draw: Callable[..., Any]) -> Any:
        out = type(template)()
        for name, kind in fields.items():
            value = getattr(template, name)
            keep = draw(st.integers(0, 3)) > 0  # most fields as they were: the rest must pass the checks
            setattr(out, name, _copy(value) if keep else draw(_field(kind, value, names)))
        return out
    return build()


def _copy(value: Any) -> Any:
    if hasattr(value, 'get_fields_and_field_types'):
        c = type(value)()
        for name in type(value).get_fields_and_field_types():
            setattr(c, name, _copy(getattr(value, name)))
        return c
    if isinstance(value, (list, tuple)):
        return [_copy(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


def _floats_of(msg: Any) -> Iterator[tuple[str, float]]:
    for name in type(msg).get_fields_and_field_types():
        v = getattr(msg, name)
        if isinstance(v, float):
            yield name, v
        elif hasattr(v, 'get_fields_and_field_types'):
            yield from ((f'{name}.{k}', x) for k, x in _floats_of(v))
        elif isinstance(v, (list, tuple, np.ndarray)):
            for i, x in enumerate(v):
                if isinstance(x, (float, np.floating)):
                    yield f'{name}[{i}]', float(x)
                elif hasattr(x, 'get_fields_and_field_types'):
                    yield from ((f'{name}[{i}].{k}', y) for k, y in _floats_of(x))


@dataclass
class Harness:
    """A node fed through its subscriptions' callbacks; what it publishes is kept per topic."""

    node: Any
    executor: Any
    outputs: dict[str, list[Any]]
    seq: dict[str, int]
    checked: dict[str, int]  #: outputs checked so far per topic (a fuzz whose node said nothing checked nothing)

    def assert_checked(self) -> None:
        assert all(self.checked.values()), self.checked

    def feed(self, topic: str, msg: Any) -> None:
        from rclpy.serialization import serialize_message
        from rclpy.subscription import Subscription

        sub = next(s for s in self.node.subscriptions if s.topic_name == topic)
        payload = serialize_message(msg) if sub.raw else msg
        self.seq[topic] = self.seq.get(topic, 0) + 1
        info = {'source_timestamp': 0, 'received_timestamp': 0, 'publication_sequence_number': self.seq[topic],
                'reception_sequence_number': None}
        if getattr(sub, '_callback_type', None) == Subscription.CallbackType.WithMessageInfo:
            sub.callback(payload, info)
        else:
            sub.callback(payload)
        self.executor.spin_once(timeout_sec=0.0)  # its timers (steps, watchdogs) as they come due


def _harness(node: Any, ctx: Any, topics: list[str]) -> Harness:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import deserialize_message

    outputs: dict[str, list[Any]] = {t: [] for t in topics}
    for pub in node.publishers:
        if pub.topic_name not in outputs:
            continue
        original = pub.publish

        def publish(msg: Any, original: Any = original, pub: Any = pub) -> None:
            m = deserialize_message(msg, pub.msg_type) if isinstance(msg, (bytes, bytearray, memoryview)) else msg
            outputs[pub.topic_name].append(m)
            original(msg)
        pub.publish = publish
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return Harness(node, ex, outputs, {}, dict.fromkeys(topics, 0))


def _fed(h: Harness) -> Iterator[Harness]:
    """A fixture's life of a harness: yielded, its outputs checked on every topic, the node ended."""
    try:
        yield h
        h.assert_checked()
    finally:
        h.executor.shutdown()
        h.node.destroy_node()


def _assert_outputs(h: Harness, bounds: dict[str, Callable[[Any], None]]) -> None:
    for topic, msgs in h.outputs.items():
        for m in msgs:
            bad = [(k, v) for k, v in _floats_of(m) if not math.isfinite(v)]
            assert not bad, (topic, bad)
            bounds[topic](m)
        h.checked[topic] += len(msgs)
        msgs.clear()


FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None, phases=[Phase.generate],
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _stream(valid: dict[str, Any], names: list[str]) -> st.SearchStrategy[list[tuple[str, Any]]]:
    """Inputs on every topic: valid ones and mutated ones, interleaved."""
    one = st.one_of(*[st.tuples(st.just(t), st.one_of(st.just(v), mutated(v, names))) for t, v in valid.items()])
    return st.lists(one, min_size=1, max_size=12)


# ----------------------------------------------------------------------------- sam-wbc


def _joint_state() -> Any:
    from sensor_msgs.msg import JointState

    return JointState(name=ARM, position=[float(v) for v in CFG.arm.home_position], velocity=[0.0] * 7,
                      effort=[0.0] * 7)


@pytest.fixture
def wbc(ros_context):
    from rclpy.parameter import Parameter

    from sam_wbc.wbc_node import WbcNode

    node = WbcNode(context=ros_context, parameter_overrides=[Parameter('trigger', value='joint_state'),
                                                               Parameter('log_throttle_s', value=10.0)])
    h = _harness(node, ros_context, ['/sam/arm/effort_command', '/sam/wbc/platform_force'])
    yield from _fed(h)


@FUZZ
@given(data=st.data())
def test_sam_wbc_takes_any_input_and_commands_within_the_torque_limits(wbc, data) -> None:
    from geometry_msgs.msg import PoseStamped

    from sam_msgs.msg import PlatformReference

    ref = PlatformReference()
    ref.header.frame_id = 'hook'
    ref.position.x, ref.position.y, ref.position.z = (float(v) for v in CFG.platform.nominal_position)
    target = PoseStamped()
    target.header.frame_id = 'hook'
    target.pose.position.z = -1.5
    target.pose.orientation.w = 1.0
    valid = {'/sam/arm/joint_states': _joint_state(), '/sam/platform/reference': ref, '/sam/ee/target_pose': target}
    limit = np.asarray(CFG.arm.torque_limit, dtype=float)

    def efforts(m: Any) -> None:
        e = np.asarray(m.effort, dtype=float)
        assert e.shape == (7,) and np.all(np.abs(e) <= limit * (1 + 1e-9)), e

    for topic, msg in data.draw(_stream(valid, ARM + ['hook', 'world'])):
        wbc.feed(topic, msg)
        wbc.feed('/sam/arm/joint_states', valid['/sam/arm/joint_states'])  # the plant answers: a step
    _assert_outputs(wbc, {'/sam/arm/effort_command': efforts, '/sam/wbc/platform_force': lambda m: None})


# ----------------------------------------------------------------------------- sam-admittance


@pytest.fixture
def admittance(ros_context):
    from rclpy.parameter import Parameter

    from sam_admittance.node import AdmittanceNode

    node = AdmittanceNode(context=ros_context, parameter_overrides=[
        Parameter('log_throttle_s', value=10.0),
        Parameter('initial_position', value=[float(v) for v in CFG.platform.nominal_position])])
    h = _harness(node, ros_context, ['/sam/platform/reference', '/sam/winch/command'])
    yield from _fed(h)


@FUZZ
@given(data=st.data())
def test_sam_admittance_takes_any_input_and_commands_inside_the_workspace_and_cable_range(admittance, data) -> None:
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from sam_description import Rigging
    from sam_msgs.msg import DriveStatus, WinchStatus

    force = WrenchStamped()
    force.header.frame_id = 'hook'
    force.wrench.force.x = 0.1
    lengths = Rigging.from_config(CFG).ik(np.asarray(CFG.platform.nominal_position, dtype=float))
    lengths = np.asarray(getattr(lengths, 'lengths', lengths), dtype=float)
    states = JointState(name=WINCHES, position=[float(v) for v in lengths], velocity=[0.0] * 3, effort=[0.0] * 3)
    status = WinchStatus(enabled=True, drives=[DriveStatus(node_id=i + 1, name=n, state=DriveStatus.STATE_OPERATION_ENABLED)
                                               for i, n in enumerate(WINCHES)])
    valid = {'/sam/wbc/platform_force': force, '/sam/winch/joint_states': states, '/sam/winch/status': status}
    lo, hi = np.asarray(CFG.platform.workspace_min, dtype=float), np.asarray(CFG.platform.workspace_max, dtype=float)
    lmin, lmax, vmax = CFG.cable.length_min, CFG.cable.length_max, CFG.cable.max_rate

    def reference(m: Any) -> None:
        x = np.array([m.position.x, m.position.y, m.position.z])
        assert np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9), x

    def command(m: Any) -> None:
        length, rate = np.asarray(m.length, dtype=float), np.asarray(m.velocity, dtype=float)
        assert length.shape == (3,) and np.all(length >= lmin - 1e-9) and np.all(length <= lmax + 1e-9), length
        assert np.all(np.abs(rate) <= vmax * (1 + 1e-6)), rate

    for topic, msg in data.draw(_stream(valid, WINCHES + ['hook', 'world'])):
        admittance.feed(topic, msg)
        admittance.feed('/sam/wbc/platform_force', force)  # the controller's next force: a step
    _assert_outputs(admittance, {'/sam/platform/reference': reference, '/sam/winch/command': command})


# ----------------------------------------------------------------------------- sam-sim


@pytest.fixture
def sim(ros_context):
    from rclpy.parameter import Parameter

    from sam_sim.node import SimNode

    node = SimNode(context=ros_context, parameter_overrides=[Parameter('winches', value='frozen')])
    h = _harness(node, ros_context, ['/sam/arm/joint_states', '/sam/sim/ground_truth'])
    node.start()  # its stepping thread: the physics runs on the wall clock beside the fuzz
    yield from _fed(h)


@FUZZ
@given(data=st.data())
def test_sam_sim_takes_any_effort_command_and_its_state_stays_finite(sim, data) -> None:
    from sensor_msgs.msg import JointState

    valid = {'/sam/arm/effort_command': JointState(name=ARM, effort=[0.0] * 7)}
    for topic, msg in data.draw(_stream(valid, ARM)):
        sim.feed(topic, msg)
    wait_for(lambda: all(sim.outputs.values()), 10, interval=0.001, message='a simulator state after the inputs')
    _assert_outputs(sim, {'/sam/arm/joint_states': lambda m: None, '/sam/sim/ground_truth': lambda m: None})


# ----------------------------------------------------------------------------- sam-winch-driver


@pytest.fixture
def driver(ros_context):
    import sys
    import uuid

    from rclpy.parameter import Parameter

    from sam_sim.epos4 import Epos4Bank
    from sam_winch_driver.node import WinchDriverNode
    from sam_winch_driver.timing import GIL_SWITCH_INTERVAL_S

    previous = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)  # as its main() does: the SYNC thread shares the process
    channel = f'fuzz-{uuid.uuid4().hex[:8]}'
    bank = Epos4Bank.open(interface='virtual', channel=channel)
    bank.start_realtime(0.002)  # the emulated drives move on the wall clock
    try:
        node = WinchDriverNode(context=ros_context, parameter_overrides=[
            Parameter('interface', value='virtual'), Parameter('channel', value=channel),
            Parameter('auto_enable', value=True), Parameter('publish_rate_hz', value=100.0),
            Parameter('sync_period_s', value=0.002),
            Parameter('heartbeat_timeout_s', value=1.0)])
        h = _harness(node, ros_context, ['/sam/winch/joint_states'])
        h.bank = bank  # type: ignore[attr-defined]
        yield from _fed(h)
        assert node.commands_rejected > 0  # the fuzz reached the checks, not only the clamp
    finally:
        bank.close()
        sys.setswitchinterval(previous)


@FUZZ
@given(data=st.data())
def test_sam_winch_driver_takes_any_command_and_moves_the_cables_within_their_range_and_speed(driver, data) -> None:
    """The drives' own positions (the emulated EPOS4s, not what the driver says) stay inside the
    cable range and move no faster than the cable speed limit, whatever comes on winch/command."""
    import time

    from sam_description import Rigging
    from sam_msgs.msg import WinchCommand

    from sam_winch_driver.status import Mode

    wait_for(lambda: driver.node.driver.mode is Mode.ENABLED, 10, message='the drives enabled')
    rig = Rigging.from_config(CFG)
    here = np.asarray(rig.ik(np.asarray(CFG.platform.nominal_position, dtype=float)).lengths, dtype=float)
    valid = {'/sam/winch/command': WinchCommand(length=[float(v) for v in here], velocity=[0.0] * 3)}
    lmin, lmax, vmax = CFG.cable.length_min, CFG.cable.length_max, CFG.cable.max_rate
    bank = driver.bank
    l0, t0 = np.asarray(bank.cable_lengths(), dtype=float), time.monotonic()
    for topic, msg in data.draw(_stream(valid, WINCHES)):
        driver.feed(topic, msg)
        time.sleep(0.002)  # a few SYNCs: the drives follow whatever was accepted
        l1, t1 = np.asarray(bank.cable_lengths(), dtype=float), time.monotonic()
        assert np.all(np.isfinite(l1)) and np.all(l1 >= lmin - 1e-6) and np.all(l1 <= lmax + 1e-6), l1
        # over the wall time between two looks (the bank's thread advances in whole 2 ms steps)
        assert np.all(np.abs(l1 - l0) <= vmax * (t1 - t0 + 0.01) + 1e-6), (l1 - l0, t1 - t0)
        l0, t0 = l1, t1

    def joint_state(m: Any) -> None:
        p, v = np.asarray(m.position, dtype=float), np.asarray(m.velocity, dtype=float)
        assert p.shape == (3,) and np.all(p >= lmin - 1e-6) and np.all(p <= lmax + 1e-6), p
        # the reported rate is a difference over 16 cycles of the cycle thread's clock, so a loaded
        # machine's scheduling shows in it (0.27 m/s at 0.25 seen); the bound on the motion itself
        # is the drives' own positions above
        assert np.all(np.abs(v) <= vmax * 1.5), v

    wait_for(lambda: driver.executor.spin_once(timeout_sec=0.01) or driver.outputs['/sam/winch/joint_states'], 5,
             interval=0.0, message='a winch state')
    _assert_outputs(driver, {'/sam/winch/joint_states': joint_state})
    assert driver.node.driver.mode is Mode.ENABLED, driver.node.driver.status().message
