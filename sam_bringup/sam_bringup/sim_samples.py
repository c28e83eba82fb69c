"""Sample bags of the simulated paper experiment 1, winches on and off (``sam-sim-samples``).

Runs :class:`sam_bringup.closed_loop.ClosedLoop` (simulator + WBC + admittance + winch driver + three
emulated EPOS4 drives on a virtual CAN bus, all in one process, deterministic) through the
``lateral`` trajectory of experiment 1 twice — winches on, then off (brakes on, COM task off) —
and writes what the real system would publish, at ``--rate-hz`` (default 50 Hz, to keep the
bags small): ``/sam/winch/joint_states`` (actual cable lengths), ``/sam/platform/reference``,
``/sam/arm/joint_states``, ``/sam/platform/imu`` (true platform orientation), ``/sam/wbc/state``
and ``/sam/sim/ground_truth``. Then ``sam-analyze`` reproduces the paper's comparison:

    sam-analyze bags/samples/sim_experiment1_winches_on --compare bags/samples/sim_experiment1_winches_off \\
        --labels "winches on" "winches off"

The recorded bags need none of this package to be read (``bags/test/test_sim_samples.py``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sam_bags.writer import BagWriter, TopicSpec
from sam_bags.msgdefs import message_definition
from sam_bags.qos import profile
from sam_bags.samples import SAMPLES_DIR, START_NS
from sam_bags.synthetic import serialize
from sam_node.cli import plain_text

TOPICS = {
    '/sam/winch/joint_states': 'sensor_msgs/msg/JointState',
    '/sam/platform/reference': 'sam_msgs/msg/PlatformReference',
    '/sam/arm/joint_states': 'sensor_msgs/msg/JointState',
    '/sam/platform/imu': 'sensor_msgs/msg/Imu',
    '/sam/wbc/state': 'sam_msgs/msg/WbcState',
    '/sam/sim/ground_truth': 'sam_msgs/msg/SimGroundTruth',
}


def _set_vec(v: Any, a: np.ndarray) -> None:
    v.x, v.y, v.z = (float(x) for x in a[:3])


def _set_pose(p: Any, pos: np.ndarray, quat_xyzw: np.ndarray) -> None:
    _set_vec(p.position, pos)
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(x) for x in quat_xyzw)


def _messages(loop: Any, traj: Any, t_traj: float, stamp_ns: int) -> dict[str, Any]:
    import pinocchio as pin
    from sensor_msgs.msg import Imu, JointState

    from sam_msgs.msg import PlatformReference, SimGroundTruth, WbcState

    ph, out, gt, ref = loop.physics, loop.last_output, loop.ground_truth(), loop.admittance.state
    msgs: dict[str, Any] = {}
    js = JointState(name=['winch_1', 'winch_2', 'winch_3'], position=ph.cable_lengths.tolist())
    msgs['/sam/winch/joint_states'] = js
    r = PlatformReference()
    _set_vec(r.position, ref.position)
    _set_vec(r.velocity, ref.velocity)
    _set_vec(r.acceleration, ref.acceleration)
    msgs['/sam/platform/reference'] = r
    msgs['/sam/arm/joint_states'] = JointState(name=list(loop.cfg.arm.joint_names), position=ph.q_arm.tolist(),
                                               velocity=ph.v_arm.tolist(), effort=out.arm_torque.tolist())
    imu = Imu()
    q = gt.platform_quaternion
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = (float(x) for x in q)
    msgs['/sam/platform/imu'] = imu
    w = WbcState(ee_error=out.ee_error.tolist(), arm_torque=out.arm_torque.tolist(),
                 platform_force=out.platform_force.tolist(), ee_force=out.ee_force.tolist(),
                 com_force=out.com_force.tolist(), elbow_force=float(out.elbow_force), holding=bool(out.holding),
                 sigma_min=float(out.sigma_min) if np.isfinite(out.sigma_min) else 0.0,
                 tasks_enabled=['ee_pose', 'com', 'elbow'] if loop.winches_enabled else ['ee_pose', 'elbow'])
    _set_pose(w.ee_pose, out.ee_position, pin.Quaternion(out.ee_rotation).coeffs())
    target = traj.sample(t_traj).pose
    _set_pose(w.ee_target, np.asarray(target.position), np.asarray(target.orientation))
    _set_vec(w.com, out.com)
    _set_vec(w.com_target, out.com_target)
    _set_vec(w.com_error, out.com_error)
    _set_vec(w.platform_position, ref.position)
    msgs['/sam/wbc/state'] = w
    g = SimGroundTruth(crane_angles=gt.crane_angles.tolist(), hook_angles=gt.hook_angles.tolist(),
                       platform_tilt=float(gt.platform_tilt), cable_lengths=gt.cable_lengths.tolist(),
                       energy=float(gt.energy))
    _set_pose(g.platform_pose, gt.platform_position, gt.platform_quaternion)
    _set_pose(g.ee_pose, gt.ee_position, gt.ee_quaternion)
    _set_vec(g.hook_position, gt.hook_position)
    _set_vec(g.com, gt.com)
    _set_vec(g.com_offset_hook, gt.com_offset_hook)
    _set_vec(g.platform_translation, gt.platform_translation)
    msgs['/sam/sim/ground_truth'] = g
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    for frame, m in zip(('platform', 'hook', 'platform', 'platform', 'hook', 'world'), msgs.values(), strict=True):
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.header.frame_id = frame
    return msgs


def _commit() -> str:
    """The checkout's commit: these bags are a snapshot of the loop's behaviour at that commit."""
    import subprocess

    try:
        out = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).parent, check=False)
    except OSError:
        return 'unknown'
    return out.stdout.strip() or 'unknown'


def write_experiment1(path: Path, *, winches_enabled: bool, rate_hz: float = 100.0, settle_s: float = 2.0,
                      link: str = 'can') -> int:
    """Simulate experiment 1 and write it as a bag at ``rate_hz``; return the message count."""
    from .closed_loop import ClosedLoop
    from .scenarios import experiment1

    with ClosedLoop(winches_enabled=winches_enabled, link=link, x_p='balanced') as loop:
        every = max(1, round(1.0 / (rate_hz * loop.dt)))
        traj = experiment1(loop)
        t_follow = loop.physics.t
        custom = {'generator': 'sam-sim-samples', 'scenario': 'experiment 1 (lateral trajectory)',
                  'winches': 'on' if winches_enabled else 'off (brakes on, COM task off)', 'link': link,
                  'source_commit': _commit()}
        with BagWriter(path, compression='zstd', custom_data=custom) as w:
            ids = {t: w.add_topic(TopicSpec(t, ty, message_definition(ty), (profile(depth=10),)))
                   for t, ty in TOPICS.items()}
            steps = round((traj.total_s + settle_s) / loop.dt)
            for k in range(steps):
                loop.step()
                if k % every:
                    continue
                stamp = START_NS + round(loop.physics.t * 1e9)
                for topic, msg in _messages(loop, traj, loop.physics.t - t_follow, stamp).items():
                    w.write(ids[topic], stamp + 100_000, serialize(msg), stamp)
            return w.message_count


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='sam-sim-samples', description=plain_text(__doc__.split('\n\n')[0]))
    ap.add_argument('--output', type=Path, default=SAMPLES_DIR, help='samples directory (default %(default)s)')
    ap.add_argument('--rate-hz', type=float, default=50.0, help='sampling rate of the bags [Hz]')
    ap.add_argument('--link', choices=('can', 'ideal'), default='can', help='winches over CAN or ideal')
    ap.add_argument('--force', action='store_true', help='replace existing bags')
    a = ap.parse_args(argv)
    for on in (True, False):
        target = a.output / f'sim_experiment1_winches_{"on" if on else "off"}'
        if target.exists():
            if not a.force:
                print(f'ERROR: {target} exists (use --force to regenerate)', file=sys.stderr)
                return 1
            shutil.rmtree(target)
        n = write_experiment1(target, winches_enabled=on, rate_hz=a.rate_hz, link=a.link)
        size = sum(f.stat().st_size for f in target.iterdir()) / 1e3
        print(f'wrote {target}/ ({n} messages, {size:.0f} kB)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
