"""Generate the sample bags shipped in ``bags/samples/`` (``python -m sam_bags.samples``).

``pick_and_place_joy``: a synthetic but plausible teleoperation of a pick-and-place on ``/sam/joy``
(:data:`JOY_TOPIC`, sensor_msgs/Joy at 50 Hz, 34 s), as ``sam-record`` records the joystick of the
robot in the default namespace: ``sam-replay bags/samples/pick_and_place_joy`` drives the
``sam-teleop`` of that robot as it is; ``--remap /sam/joy:=/sam2/joy`` another robot's. Layout of the ``joy`` package for an Xbox pad (xpad driver):

    axes    0 left stick x (left = +1)    1 left stick y (up = +1)     2 LT (released = +1, pressed = -1)
            3 right stick x (left = +1)   4 right stick y (up = +1)    5 RT (released = +1)
            6 d-pad x                     7 d-pad y
    buttons 0 A  1 B  2 X  3 Y  4 LB  5 RB  6 back  7 start  8 guide  9 left stick  10 right stick

The deadman (enable) button is LB (button 4): released for the first 2 s and the last 3 s,
held throughout the motion. Suggested teleop mapping: left stick = EE x/y, right stick y = EE
z, right stick x = EE yaw. Phases: idle, approach, descend, hold (grasp), lift, transport
with a yaw turn, lower, hold (release), retreat, idle. Stick values are smooth ramps plus a
little hand tremor, quantised like a 16-bit axis, with the ``joy`` node's 0.05 deadzone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .writer import BagWriter, TopicSpec
from .msgdefs import message_definition
from .qos import profile
from .synthetic import serialize

SAMPLES_DIR = Path(__file__).resolve().parent.parent / 'samples'
RATE_HZ = 50.0
DEADMAN_BUTTON = 4
#: the sample's topic: the joystick of the robot in the default namespace (``sam_node.NAMESPACE``)
JOY_TOPIC = '/sam/joy'
START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z: fixed, so the bag is reproducible

#: (start [s], end [s], {axis: value}) stick targets of each phase; ramps of 0.4 s in between.
PHASES: list[tuple[float, float, dict[int, float]]] = [
    (3.0, 8.0, {1: 0.6, 0: -0.15}),          # approach: forward, a little to the right
    (8.5, 11.0, {4: -0.5}),                   # descend
    (13.0, 15.5, {4: 0.55}),                  # lift
    (16.0, 22.0, {0: 0.7, 1: -0.2, 3: 0.4}),  # transport to the left, turning
    (22.5, 25.0, {4: -0.45}),                 # lower
    (26.5, 29.0, {4: 0.6, 1: -0.3}),          # retreat up and back
]
DEADMAN = (2.0, 31.0)  #: held between these times [s]
DURATION_S = 34.0


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def joy_sequence(seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t [s], axes (n, 8), buttons (n, 11)) of the pick-and-place teleoperation."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(DURATION_S * RATE_HZ)) / RATE_HZ
    axes = np.zeros((len(t), 8))
    ramp = 0.4
    for a, b, targets in PHASES:
        env = _smoothstep((t - a) / ramp) * (1 - _smoothstep((t - (b - ramp)) / ramp))
        for ax, v in targets.items():
            axes[:, ax] += v * env
    moving = np.abs(axes[:, [0, 1, 3, 4]]).max(axis=1) > 0
    tremor = 0.03 * rng.standard_normal((len(t), 4)).cumsum(axis=0) / np.sqrt(np.arange(1, len(t) + 1))[:, None]
    axes[:, [0, 1, 3, 4]] += np.where(moving[:, None], tremor + 0.01 * rng.standard_normal((len(t), 4)), 0.0)
    axes[:, [0, 1, 3, 4]] = np.clip(axes[:, [0, 1, 3, 4]], -1.0, 1.0)
    axes[np.abs(axes) < 0.05] = 0.0  # joy's deadzone
    axes = np.round(axes * 32767) / 32767  # 16-bit axis resolution
    axes[:, 2] = 1.0  # triggers released
    axes[:, 5] = 1.0
    buttons = np.zeros((len(t), 11), dtype=np.int32)
    buttons[(t >= DEADMAN[0]) & (t < DEADMAN[1]), DEADMAN_BUTTON] = 1
    return t, axes, buttons


def write_pick_and_place_joy(path: Path) -> int:
    """Write the Joy sample bag to ``path`` (a new directory); return the message count."""
    from sensor_msgs.msg import Joy

    t, axes, buttons = joy_sequence()
    spec = TopicSpec(JOY_TOPIC, 'sensor_msgs/msg/Joy', message_definition('sensor_msgs/msg/Joy'),
                     (profile(depth=10),))
    custom = {'description': 'synthetic pick-and-place teleoperation, Xbox layout (joy package)',
              'deadman_button': str(DEADMAN_BUTTON), 'generator': 'python -m sam_bags.samples'}
    with BagWriter(path, compression='zstd', custom_data=custom) as w:
        tid = w.add_topic(spec)
        for i, ti in enumerate(t):
            stamp = START_NS + round(ti * 1e9)
            m = Joy(axes=axes[i].tolist(), buttons=buttons[i].tolist())
            m.header.frame_id = 'joy'
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            w.write(tid, stamp + 150_000, serialize(m), stamp)
    return len(t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m sam_bags.samples', description='(Re)generate the sample bags.')
    ap.add_argument('--output', type=Path, default=SAMPLES_DIR, help='samples directory (default %(default)s)')
    ap.add_argument('--force', action='store_true', help='replace existing sample bags')
    a = ap.parse_args(argv)
    target = a.output / 'pick_and_place_joy'
    if target.exists():
        if not a.force:
            print(f'ERROR: {target} exists (use --force to regenerate)', file=sys.stderr)
            return 1
        import shutil

        shutil.rmtree(target)
    a.output.mkdir(parents=True, exist_ok=True)
    n = write_pick_and_place_joy(target)
    print(f'wrote {target}/ ({n} {JOY_TOPIC} messages, {sum(f.stat().st_size for f in target.iterdir()) / 1e3:.0f} kB)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
