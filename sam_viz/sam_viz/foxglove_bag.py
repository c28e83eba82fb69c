"""``sam-foxglove-bag BAG``: sam-foxglove's computed channels for a recorded bag, as an MCAP file
that Foxglove opens together with the bag.

A bag holds what the graph sent (the cable lengths, the arm joints, the IMU, tf, the model); the
scene of cables, hook vertical and COM, the COM offset and the tilt are what ``sam-foxglove``
computes live, and a bag opened directly in Foxglove has none of them. This tool computes them
from the bag with the live view's own code and writes them beside it, by default as
``BAG/foxglove_view.mcap``: open both files together in Foxglove (Open local file(s), select the
bag's ``.mcap`` and this one; Foxglove merges files opened together into one timeline) with the
layout ``sam_viz/layouts/sam_live.json``, and every panel of the layout shows the bag.

Channels written (the live view's names, schemas and encodings, under ``--namespace``):

- ``foxglove/scene`` foxglove.SceneUpdate (protobuf), frame ``hook``: the cables, the hook
  vertical, the COM, its vertical and its ground projection
  (:meth:`sam_viz.foxglove_scene.SceneModel.scene`);
- ``foxglove/com`` JSON: the system COM in ``hook`` and its offset from the hook vertical
  (:func:`sam_viz.foxglove_scene.com_document`);
- ``foxglove/tilt`` JSON: the platform's roll, pitch and tilt from ``platform/imu``
  (:func:`sam_viz.foxglove_scene.tilt_document`), when the bag has an IMU.

The state at each tick is what the live view holds: per input its newest good sample received by
then (:func:`sam_viz.render.read_inputs`: the same rejections, a NaN or an Inf, lengths with no
platform position, an orientation that is no unit quaternion). Ticks are ``--rate`` per second of
the bag's receive time (sam-foxglove's ``rate_hz``), from the first moment with good cable lengths
and arm joints; a channel is written at a tick only when one of its inputs has a new sample, as
live. Each message's log time is the receive time of its newest input (the bag's clock, so the
two files line up), its header stamp that input's header stamp (the graph's clock, which tf's
stamps are on).

Prints the bag, the file written and the messages per channel; a progress line on long bags;
an error is one ``ERROR:`` line on stderr (exit status 1). No ROS needed.

Example::

    sam-foxglove-bag out/demo/winches_on
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import foxglove
import numpy as np
from foxglove import Channel
from foxglove.channels import SceneUpdateChannel

from sam_bags.errors import BagError
from sam_node.cli import plain_text

from .foxglove_scene import (
    COM_CHANNEL,
    SCENE_CHANNEL,
    TILT_CHANNEL,
    SceneModel,
    ViewInputError,
    com_document,
    encode_json,
    json_schema,
    tilt_document,
)
from .frames import FrameError, tilt_angles
from .render import DEFAULT_GROUND_DEPTH, Input, RenderError, read_inputs

DEFAULT_NAME = 'foxglove_view.mcap'
DEFAULT_RATE_HZ = 25.0
DEFAULT_NAMESPACE = '/sam'


class FoxgloveBagError(ValueError):
    """A bag or an option the view's channels cannot be written from (the message says why)."""


@dataclass
class Written:
    """What :func:`write_view` wrote."""

    bag: Path
    out: Path
    ticks: int  #: ticks of the grid (``rate_hz`` over the bag)
    messages: dict[str, int] = field(default_factory=dict)  #: channel name -> messages written
    notes: list[str] = field(default_factory=list)


def _newest_good(inp: Input, t_ns: np.ndarray) -> np.ndarray:
    """Per time of ``t_ns`` [ns from the bag start], the index of ``inp``'s newest good sample
    received at or before it; -1 where there is none."""
    good = np.flatnonzero(inp.good)
    k = np.searchsorted(inp.t_ns[good], t_ns, side='right') - 1
    return np.where(k >= 0, good[np.maximum(k, 0)], -1)


def write_view(bag: Path | str, out: Path | str | None = None, *, rate_hz: float = DEFAULT_RATE_HZ,
               namespace: str = DEFAULT_NAMESPACE, ground_depth: float = DEFAULT_GROUND_DEPTH,
               frame_prefix: str = '', tilt_from_imu: bool = True, overwrite: bool = False,
               progress: Callable[[float], None] | None = None) -> Written:
    """Write the view's computed channels of ``bag`` to ``out`` (default ``BAG/foxglove_view.mcap``).

    ``progress`` is called now and then with the fraction done.
    """
    if not (np.isfinite(rate_hz) and 0.1 <= rate_hz <= 1000.0):
        raise FoxgloveBagError(f'--rate {rate_hz:g}: expected 0.1 .. 1000 Hz')
    if not (np.isfinite(ground_depth) and 0.1 <= ground_depth <= 100.0):
        raise FoxgloveBagError(f'--ground-depth {ground_depth:g}: expected 0.1 .. 100 m')
    if not namespace.startswith('/'):
        raise FoxgloveBagError(f'--namespace {namespace!r}: expected an absolute name such as /sam')
    bag = Path(bag)
    path = Path(out) if out is not None else (bag if bag.is_dir() else bag.parent) / DEFAULT_NAME
    if path.exists() and not overwrite:
        raise FoxgloveBagError(f'{path} exists (--overwrite replaces it)')
    model = SceneModel()
    try:
        inputs = read_inputs(bag, model.frames)
    except (RenderError, BagError, OSError) as exc:
        raise FoxgloveBagError(str(exc)) from None
    winch, arm, imu = inputs.winch, inputs.arm, inputs.imu
    if not winch.good.any() or not arm.good.any():
        raise FoxgloveBagError(f'{bag}: no good cable lengths or arm joints to draw (all rejected)')
    first = max(int(winch.t_ns[winch.good][0]), int(arm.t_ns[arm.good][0]))
    period = round(1e9 / rate_hz)
    end = round(inputs.duration_s * 1e9)
    grid = np.arange(first, end + 1, period, dtype=np.int64)
    kw, ka = _newest_good(winch, grid), _newest_good(arm, grid)
    ki = _newest_good(imu, grid) if imu is not None else np.full(len(grid), -1)
    notes = list(inputs.notes)
    ns = namespace.rstrip('/')
    names = {c: f'{ns}/{c}' for c in (SCENE_CHANNEL, COM_CHANNEL, TILT_CHANNEL)}
    written = Written(bag, path, len(grid), {names[c]: 0 for c in names}, notes)
    skipped = 0

    ctx = foxglove.Context()
    writer = foxglove.open_mcap(path, allow_overwrite=overwrite, context=ctx)
    try:
        ch_scene = SceneUpdateChannel(names[SCENE_CHANNEL], context=ctx)
        ch_com = Channel(names[COM_CHANNEL], schema=json_schema(COM_CHANNEL), message_encoding='json', context=ctx)
        ch_tilt = Channel(names[TILT_CHANNEL], schema=json_schema(TILT_CHANNEL), message_encoding='json', context=ctx)
        start = inputs.start_ns
        prev = (-1, -1, -1)
        com = None
        tilt = (0.0, 0.0)
        last_report = time.monotonic()
        for n, (w, a, i) in enumerate(zip(kw.tolist(), ka.tolist(), ki.tolist(), strict=True)):
            new_w, new_a, new_i = w != prev[0], a != prev[1], i >= 0 and i != prev[2]
            prev = (w, a, i)
            if not (new_w or new_a or new_i):
                continue
            x_p = inputs.x_p[w]
            if new_i:
                quat = imu.values[i]  # type: ignore[union-attr]
                tilt = tilt_angles(quat)
                stamp = int(imu.stamp_ns[i])  # type: ignore[union-attr,index]
                ch_tilt.log(encode_json(tilt_document(quat, tilt, stamp)), log_time=start + int(imu.t_ns[i]))  # type: ignore[union-attr]
                written.messages[names[TILT_CHANNEL]] += 1
            # the live view's stamps: the COM's is its newest input's, the scene's its newest of all three
            com_in = max((int(winch.t_ns[w]), int(winch.stamp_ns[w])), (int(arm.t_ns[a]), int(arm.stamp_ns[a])))  # type: ignore[index]
            scene_in = max(com_in, (int(imu.t_ns[i]), int(imu.stamp_ns[i])) if i >= 0 else com_in)  # type: ignore[union-attr,index]
            try:
                if new_w or new_a:
                    com = model.com(x_p, arm.values[a])
                    ch_com.log(encode_json(com_document(com, com_in[1], frame_prefix + 'hook')), log_time=start + com_in[0])
                    written.messages[names[COM_CHANNEL]] += 1
                scene = model.scene(x_p, com, tilt if tilt_from_imu else (0.0, 0.0), scene_in[1],
                                    ground_depth=ground_depth, frame_prefix=frame_prefix)
            except (FrameError, ViewInputError, ValueError):
                skipped += 1  # as live: not sent, the last good state stays in the viewer
                continue
            ch_scene.log(scene, log_time=start + scene_in[0])
            written.messages[names[SCENE_CHANNEL]] += 1
            if progress is not None and time.monotonic() - last_report > 2.0:
                progress(n / len(grid))
                last_report = time.monotonic()
    finally:
        writer.close()
    if skipped:
        notes.append(f'{skipped} ticks not drawn (a state the view refuses to draw)')
    return written


def report(w: Written) -> str:
    lines = [f'{w.bag}: {w.ticks} ticks', f'wrote {w.out}']
    lines += [f'  {name}: {count} messages' for name, count in w.messages.items()]
    lines += [f'note: {n}' for n in w.notes]
    lines.append(f'open {w.out.name} together with the bag\'s .mcap in Foxglove, layout sam_viz/layouts/sam_live.json')
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='sam-foxglove-bag', description=plain_text(__doc__),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bag', type=Path, help='the bag (its folder or its .mcap file)')
    ap.add_argument('--out', type=Path, default=None, help=f'the MCAP file to write (default BAG/{DEFAULT_NAME})')
    ap.add_argument('--overwrite', action='store_true', help='replace --out if it exists')
    ap.add_argument('--rate', type=float, default=DEFAULT_RATE_HZ,
                    help=f'ticks per second of the bag [Hz], 0.1 .. 1000 (default {DEFAULT_RATE_HZ:g}, sam-foxglove\'s rate_hz)')
    ap.add_argument('--namespace', default=DEFAULT_NAMESPACE,
                    help=f'the robot\'s namespace, prefixed to the channel names (default {DEFAULT_NAMESPACE})')
    ap.add_argument('--frame-prefix', default='', help='prefixed to the scene\'s frame (as sam-foxglove\'s frame_prefix)')
    ap.add_argument('--ground-depth', type=float, default=DEFAULT_GROUND_DEPTH,
                    help=f'depth of the drawn ground plane below the hook A [m] (default {DEFAULT_GROUND_DEPTH:g})')
    ap.add_argument('--level', action='store_true', help='draw the platform level (sam-foxglove\'s tilt_from_imu:=false)')
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def progress(frac: float) -> None:
        print(f'sam-foxglove-bag: {100 * frac:.0f} %', file=sys.stderr, flush=True)

    try:
        w = write_view(args.bag, args.out, rate_hz=args.rate, namespace=args.namespace,
                       ground_depth=args.ground_depth, frame_prefix=args.frame_prefix,
                       tilt_from_imu=not args.level, overwrite=args.overwrite, progress=progress)
    except FoxgloveBagError as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    print(report(w))
    return 0


if __name__ == '__main__':
    sys.exit(main())
