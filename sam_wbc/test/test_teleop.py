"""Teleop core: Joy -> twist -> pose target, deadman, timeout, workspace, bad input (no ROS)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from sam_wbc.teleop import (
    InputRejected,
    ParameterError,
    Pose,
    Teleop,
    TeleopConfig,
    Workspace,
    arm_reach,
    quat_angle,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)

ANCHOR = Pose.validated([-0.7, 0.0, -1.7], [1.0, 0.0, 0.0, 0.0])  # EE pointing down-ish, in the box
BIG = Workspace(np.array([-5.0, -5.0, -5.0]), np.array([5.0, 5.0, 5.0]))
N_AXES, N_BUTTONS = 8, 11  # an Xbox pad on the Linux joystick driver


def joy(*, enable: bool = True, turbo: bool = False, **axes: float) -> tuple[list[float], list[int]]:
    """A Joy message for the default mapping: x=axis 1, y=axis 0, z=axis 4, yaw=axis 3."""
    a = [0.0] * N_AXES
    index = {'x': 1, 'y': 0, 'z': 4, 'yaw': 3, 'roll': 6, 'pitch': 7}
    for k, v in axes.items():
        a[index[k]] = v
    b = [0] * N_BUTTONS
    b[4] = int(enable)
    b[5] = int(turbo)
    return a, b


def make(**overrides: object) -> Teleop:
    kw: dict[str, object] = {'workspace': BIG, 'max_lead_m': 0.0, 'state_timeout_s': 0.0}
    kw.update(overrides)
    t = Teleop(TeleopConfig(**kw))
    t.on_measured(ANCHOR, 0.0)
    return t


def run(t: Teleop, messages: list[tuple[float, tuple[list[float], list[int]]]], until: float,
        rate_hz: float = 100.0) -> list[tuple[float, Pose]]:
    """Scripted session: Joy messages at their times, steps at ``rate_hz``; returns (time, target)."""
    out, queue = [], sorted(messages, key=lambda m: m[0])
    n = round(until * rate_hz)
    for k in range(n + 1):
        now = k / rate_hz
        while queue and queue[0][0] <= now + 1e-12:
            _, (a, b) = queue.pop(0)
            t.on_joy(a, b, now)
        out.append((now, t.step(now).target))
    return out


def test_quaternion_helpers_agree_with_rotation_matrices() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        a = quat_normalize(rng.normal(size=4))
        b = quat_normalize(rng.normal(size=4))
        assert np.allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
        v = rng.normal(size=3)
        R = quat_to_matrix(quat_from_rotvec(v))
        # Rodrigues: R v = v and the angle is |v| (mod 2 pi)
        assert np.allclose(R @ v, v, atol=1e-12)
        angle = math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        assert angle == pytest.approx(min(np.linalg.norm(v) % (2 * math.pi),
                                          2 * math.pi - np.linalg.norm(v) % (2 * math.pi)), abs=1e-9)


def test_nothing_is_published_before_the_anchor() -> None:
    t = Teleop(TeleopConfig(workspace=BIG))
    t.on_joy(*joy(x=1.0), 0.0)
    s = t.step(0.0)
    assert s.target is None and 'measured EE pose' in s.hold_reason
    assert t.on_measured(ANCHOR, 0.01) is True
    assert t.step(0.01).target is ANCHOR
    # later measurements do not move the target: only the joystick does (0.01 s at full +x here)
    assert t.on_measured(Pose(ANCHOR.position + 0.1, ANCHOR.orientation), 0.02) is False
    assert t.target.position - ANCHOR.position == pytest.approx([0.01 * t.config.scale_linear[0], 0, 0], abs=1e-12)


def test_target_starts_at_the_measured_pose_and_a_scripted_sequence_moves_it_as_configured() -> None:
    t = make()
    # 1 s of full +x, then 1 s of half -y with turbo, then 0.5 s of full +z, then release.
    msgs = [(0.0, joy(x=1.0)), (1.0, joy(y=-0.5, turbo=True)), (2.0, joy(z=1.0)), (2.5, joy(enable=False))]
    # Joy keeps arriving (autorepeat at 20 Hz) so the timeout never fires.
    repeated = []
    for t0, m in msgs:
        nxt = next((t1 for t1, _ in msgs if t1 > t0), 3.0)
        repeated += [(t0 + k * 0.05, m) for k in range(round((nxt - t0) / 0.05))]
    trace = run(t, repeated, until=3.0)
    assert np.array_equal(trace[0][1].position, ANCHOR.position)
    at = {round(now, 2): pose for now, pose in trace}
    c = t.config
    assert at[1.0].position - ANCHOR.position == pytest.approx([c.scale_linear[0] * 1.0, 0, 0], abs=1e-9)
    # turbo scale on y, half deflection, for 1 s (Joy y axis is axis 0; +axis means +y)
    assert at[2.0].position - at[1.0].position == pytest.approx([0, -0.5 * c.scale_linear_turbo[1], 0], abs=1e-9)
    assert at[2.5].position - at[2.0].position == pytest.approx([0, 0, 0.5 * c.scale_linear[2]], abs=1e-9)
    # released: holds
    assert np.array_equal(at[3.0].position, at[2.5].position)
    # orientation untouched by linear motion
    assert np.array_equal(at[3.0].orientation, ANCHOR.orientation)


def test_yaw_rotates_about_hook_z_and_ee_frame_moves_along_the_tool_axes() -> None:
    t = make()
    trace = run(t, [(k * 0.05, joy(yaw=1.0)) for k in range(20)], until=1.0)
    q = trace[-1][1].orientation
    expected = quat_multiply(quat_from_rotvec(np.array([0, 0, t.config.scale_angular[2] * 1.0])), ANCHOR.orientation)
    assert quat_angle(q, quat_normalize(expected)) < 1e-9
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)

    t = make(velocity_frame='ee')
    trace = run(t, [(k * 0.05, joy(x=1.0)) for k in range(20)], until=1.0)
    # ANCHOR is a rotation of pi about x: the tool's x axis is hook x.
    R = quat_to_matrix(ANCHOR.orientation)
    assert trace[-1][1].position - ANCHOR.position == pytest.approx(R @ [t.config.scale_linear[0], 0, 0], abs=1e-9)
    t = make(velocity_frame='ee')
    trace = run(t, [(k * 0.05, joy(z=1.0)) for k in range(20)], until=1.0)
    # ... and its z axis points down in hook
    assert trace[-1][1].position - ANCHOR.position == pytest.approx([0, 0, -t.config.scale_linear[2]], abs=1e-9)


def test_no_deadman_no_motion() -> None:
    t = make()
    trace = run(t, [(k * 0.05, joy(enable=False, turbo=True, x=1.0, y=1.0, z=-1.0, yaw=1.0)) for k in range(40)],
                until=2.0)
    for _, pose in trace:
        assert np.array_equal(pose.position, ANCHOR.position)
        assert np.array_equal(pose.orientation, ANCHOR.orientation)


def test_joystick_timeout_holds_then_resumes() -> None:
    t = make(timeout_s=0.3)
    # one single Joy at t=0 with full +x, then silence
    trace = run(t, [(0.0, joy(x=1.0))], until=2.0)
    at = {round(now, 2): pose for now, pose in trace}
    v = t.config.scale_linear[0]
    assert at[0.3].position[0] - ANCHOR.position[0] == pytest.approx(0.3 * v, abs=1e-9)
    for now in (0.31, 0.5, 1.0, 2.0):
        assert at[now].position[0] == pytest.approx(at[0.3].position[0], abs=1e-12)
    step = t.step(2.01)
    assert 'timeout' in step.hold_reason and not step.moving
    # a fresh message resumes, from where it held (no jump)
    t.on_joy(*joy(x=1.0), 2.02)
    t.step(2.02)
    s = t.step(2.12)
    assert s.moving and s.target.position[0] - at[2.0].position[0] == pytest.approx(0.1 * v, abs=1e-9)


def test_stale_measured_pose_holds() -> None:
    t = make(state_timeout_s=0.5)
    trace = run(t, [(k * 0.05, joy(x=1.0)) for k in range(40)], until=2.0)
    at = {round(now, 2): pose for now, pose in trace}
    assert at[0.5].position[0] > ANCHOR.position[0]
    assert at[2.0].position[0] == pytest.approx(at[0.5].position[0], abs=1e-12)
    assert 'old' in t.step(2.01).hold_reason


def test_workspace_clamp_stops_at_the_box_and_reports() -> None:
    box = Workspace(np.array([-0.8, -0.3, -2.0]), np.array([-0.6, 0.3, -1.5]))
    t = make(workspace=box, scale_linear=(0.2, 0.2, 0.2))
    trace = run(t, [(k * 0.05, joy(x=1.0, y=1.0)) for k in range(60)], until=3.0)
    final = trace[-1][1].position
    assert final == pytest.approx([-0.6, 0.3, -1.7], abs=1e-12)
    assert all(box.contains(p.position) for _, p in trace)
    t.on_joy(*joy(x=1.0), 3.01)
    s = t.step(3.02)
    assert s.clamped and any('x = ' in r and '> -0.600' in r for r in s.clamped)
    # and it can leave the limit again at once
    t.on_joy(*joy(x=-1.0), 3.03)
    t.step(3.03)
    assert t.step(3.13).target.position[0] < -0.6


def test_reach_sphere_and_outside_anchor_never_jump() -> None:
    ws = Workspace(np.array([-2.0, -2.0, -3.0]), np.array([2.0, 2.0, 0.0]), reach_center=np.array([0, 0, -1.3]),
                   reach_radius=0.5)
    t = make(workspace=ws, scale_linear=(0.5, 0.5, 0.5))
    # ANCHOR is 0.86 m from the centre: outside the sphere. Moving outwards (-x) is blocked ...
    before = ANCHOR.position.copy()
    trace = run(t, [(k * 0.05, joy(x=-1.0)) for k in range(10)], until=0.5)
    r0 = np.linalg.norm(before - ws.reach_center)
    assert all(np.linalg.norm(p.position - ws.reach_center) <= r0 + 1e-12 for _, p in trace)
    # ... moving inwards (+x) is allowed, smoothly (no step larger than v*dt)
    t2 = make(workspace=ws, scale_linear=(0.5, 0.5, 0.5))
    trace = run(t2, [(k * 0.05, joy(x=1.0)) for k in range(40)], until=2.0)
    steps = [np.linalg.norm(b[1].position - a[1].position) for a, b in itertools.pairwise(trace)]
    assert max(steps) <= 0.5 * 0.01 + 1e-12
    assert np.linalg.norm(trace[-1][1].position - ws.reach_center) <= 0.5 + 1e-9


def test_leash_keeps_the_target_near_the_measured_ee() -> None:
    t = make(max_lead_m=0.05, scale_linear=(0.2, 0.2, 0.2))
    trace = run(t, [(k * 0.05, joy(x=1.0)) for k in range(40)], until=2.0)  # measured never moves
    assert trace[-1][1].position[0] - ANCHOR.position[0] == pytest.approx(0.05, abs=1e-9)
    s = t.step(2.0 + 0.01)
    assert any('ahead of the measured EE' in r for r in s.clamped) or not s.moving
    # when the EE follows, the target may go on (the joystick still commands 0.2 m/s)
    t.on_measured(Pose(ANCHOR.position + [0.05, 0, 0], ANCHOR.orientation), 2.01)
    assert t.step(2.11).target.position[0] - ANCHOR.position[0] == pytest.approx(0.07, abs=1e-9)


def test_reanchor_moves_the_target_to_the_measured_pose() -> None:
    t = make()
    run(t, [(k * 0.05, joy(x=1.0)) for k in range(20)], until=1.0)
    moved = Pose(ANCHOR.position + [0.01, 0.02, 0.0], ANCHOR.orientation)
    t.on_measured(moved, 1.0)
    assert t.reanchor()
    assert np.array_equal(t.target.position, moved.position)


@pytest.mark.parametrize(('axes', 'buttons', 'reason'), [
    ([0.0] * 3, [0] * 11, '3 axes, the mapping needs 5 (axis_linear.z = 4)'),
    ([0.0] * 8, [0] * 4, '4 buttons, the mapping needs 6 (enable_turbo_button = 5)'),
    ([0.0, float('nan')] + [0.0] * 6, [0, 0, 0, 0, 1] + [0] * 6, 'non-finite value on mapped axes [1]'),
    ([0.0] * 3 + [float('inf')] + [0.0] * 4, [0, 0, 0, 0, 1] + [0] * 6, 'non-finite value on mapped axes [3]'),
])
def test_bad_joy_is_rejected_with_a_reason_and_stops_motion(axes: list[float], buttons: list[int],
                                                            reason: str) -> None:
    t = make()
    t.on_joy(*joy(x=1.0), 0.0)
    t.step(0.0)
    p_good = t.step(0.1).target.position.copy()
    with pytest.raises(InputRejected) as e:
        t.on_joy(axes, buttons, 0.1)
    assert reason in e.value.reason
    # holding: the last good target, no more motion
    assert np.array_equal(t.step(0.2).target.position, p_good)
    assert np.array_equal(t.step(0.3).target.position, p_good)


def test_nan_on_an_unmapped_axis_is_ignored_and_out_of_range_axes_are_clipped() -> None:
    t = make()
    a, b = joy(x=1.7)
    a[2] = float('nan')  # axis 2 is not mapped
    cmd = t.on_joy(a, b, 0.0)
    assert cmd.clipped == (1,) and cmd.twist[0] == pytest.approx(t.config.scale_linear[0])


@pytest.mark.parametrize(('position', 'orientation', 'reason'), [
    ([0.0, float('nan'), 0.0], [0, 0, 0, 1], 'non-finite'),
    ([0.0, 0.0, 0.0], [0, 0, 0, 2.0], 'quaternion norm 2'),
    ([0.0, 0.0, 0.0], [0, 0, 0, 0.0], 'quaternion norm 0'),
    ([0.0, 0.0], [0, 0, 0, 1.0], 'shapes'),
])
def test_bad_poses_are_rejected(position: list[float], orientation: list[float], reason: str) -> None:
    with pytest.raises(InputRejected, match=reason):
        Pose.validated(position, orientation)


def test_nearly_unit_quaternions_are_renormalised() -> None:
    p = Pose.validated([0, 0, 0], [0.0, 0.0, 0.0, 1.004])
    assert np.linalg.norm(p.orientation) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize(('kwargs', 'name'), [
    ({'enable_button': -1}, 'enable_button'),
    ({'enable_button': 1.5}, 'enable_button'),
    ({'enable_turbo_button': 99}, 'enable_turbo_button'),
    ({'axis_linear': (1, 0, -2)}, 'axis_linear.z'),
    ({'scale_linear': (0.05, 5.0, 0.05)}, 'scale_linear.y'),
    ({'scale_angular_turbo': (0.1, 0.1, float('nan'))}, 'scale_angular_turbo.yaw'),
    ({'velocity_frame': 'world'}, 'velocity_frame'),
    ({'timeout_s': 0.0}, 'timeout_s'),
    ({'max_lead_m': -0.1}, 'max_lead_m'),
])
def test_invalid_configuration_names_the_parameter_and_range(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ParameterError) as e:
        TeleopConfig(**kwargs)
    assert e.value.name == name and 'expected' in str(e.value)


def test_invalid_workspace_names_the_parameter() -> None:
    with pytest.raises(ParameterError, match="'workspace_max'"):
        Workspace(np.array([0.0, 0.0, 0.0]), np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ParameterError, match="'workspace_min'"):
        Workspace(np.array([0.0, float('nan'), 0.0]), np.array([1.0, 1.0, 1.0]))
    with pytest.raises(ParameterError, match="'reach_radius_m'"):
        Workspace(np.zeros(3), np.ones(3), reach_radius=-1.0)


def test_arm_reach_matches_the_model() -> None:
    """The reach sphere's centre is the LWR shoulder (joint 2) of the Pinocchio model."""
    import pinocchio as pin
    from sam_description.model import load_reduced_model

    m = load_reduced_model()
    d = m.data()
    q = pin.neutral(m.model)
    q[m.platform_idx] = m.config.platform.nominal_position
    rng = np.random.default_rng(3)
    center, reach = arm_reach(m.config)
    pin.forwardKinematics(m.model, d, q)
    assert d.oMi[m.model.getJointId('lwr_joint_2')].translation == pytest.approx(center, abs=1e-12)
    for _ in range(200):
        q[m.arm_idx] = rng.uniform(-np.pi, np.pi, 7)
        pin.framesForwardKinematics(m.model, d, q)
        assert np.linalg.norm(d.oMf[m.ee_frame].translation - center) <= reach + 1e-9
    # the bound is tight: the stretched arm reaches it
    q[m.arm_idx] = 0.0
    pin.framesForwardKinematics(m.model, d, q)
    assert np.linalg.norm(d.oMf[m.ee_frame].translation - center) == pytest.approx(reach, abs=1e-9)


def test_reach_sphere_follows_the_shoulder() -> None:
    """The platform carries the shoulder: the reach limit moves with it (no stale nominal centre)."""
    ws = Workspace(np.array([-2.0, -2.0, -3.0]), np.array([2.0, 2.0, 0.0]), reach_center=np.zeros(3), reach_radius=0.9)
    t = Teleop(TeleopConfig(workspace=ws, max_lead_m=0.0, state_timeout_s=0.0, scale_linear=(0.5, 0.5, 0.5)))
    shoulder = np.array([0.0, 0.0, -1.3355])
    t.on_measured(ANCHOR, 0.0, shoulder=shoulder)
    assert np.array_equal(t.workspace.reach_center, shoulder)
    trace = run(t, [(k * 0.05, joy(x=-1.0)) for k in range(80)], until=4.0)
    assert np.linalg.norm(trace[-1][1].position - shoulder) == pytest.approx(0.9, abs=1e-9)
    # the platform moves 0.2 m towards -x: the arm can reach 0.2 m further
    t.on_measured(ANCHOR, 4.0, shoulder=shoulder + [-0.2, 0, 0])
    t.on_joy(*joy(x=-1.0), 4.0)
    trace = run(t, [(4.0 + k * 0.05, joy(x=-1.0)) for k in range(80)], until=4.0)
    assert np.linalg.norm(trace[-1][1].position - (shoulder + [-0.2, 0, 0])) == pytest.approx(0.9, abs=1e-9)
    with pytest.raises(InputRejected):
        t.on_measured(ANCHOR, 9.0, shoulder=np.array([np.nan, 0, 0]))


def test_clamp_holds_box_and_reach_exactly_when_leash_and_sphere_both_bind() -> None:
    rng = np.random.default_rng(7)
    ws = Workspace(np.array([-0.9, -0.9, -2.25]), np.array([0.9, 0.9, -1.05]), reach_center=np.array([0, 0, -1.3355]),
                   reach_radius=0.9)
    for _ in range(500):
        prev = ws.clamp(ws.reach_center + rng.normal(size=3) * 0.5)
        leash = prev + rng.normal(size=3) * 0.05
        p = prev + rng.normal(size=3) * 0.1
        q = ws.clamp(p, previous=prev, leash_center=leash, leash_radius=0.1)
        r_prev = np.linalg.norm(prev - ws.reach_center)
        assert np.all(q >= np.minimum(ws.lower, prev) - 1e-12) and np.all(q <= np.maximum(ws.upper, prev) + 1e-12)
        assert np.linalg.norm(q - ws.reach_center) <= max(0.9, r_prev) + 1e-12
        assert np.linalg.norm(q - leash) <= max(0.1, np.linalg.norm(prev - leash)) + 1e-6


def test_the_last_increment_before_a_release_is_reported_as_motion() -> None:
    """on_joy advances the target to the release time; the next step() must still say 'moving'
    (the node publishes only moving targets: the last increment would be lost otherwise)."""
    t = make()
    t.on_joy(*joy(x=1.0), 0.0)
    assert t.step(0.0).moving  # the anchor itself: first step
    t.on_joy(*joy(enable=False), 0.05)
    s = t.step(0.06)
    assert s.moving and s.target.position[0] - ANCHOR.position[0] == pytest.approx(0.05 * 0.05, abs=1e-12)
    assert not t.step(0.07).moving
