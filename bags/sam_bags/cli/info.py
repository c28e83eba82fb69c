"""``python -m sam_bags.info BAG``: what ``ros2 bag info`` prints, for machines without rosbag2."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..reader import Bag
from ..errors import BagError


def format_info(bag: Bag) -> str:
    """The bag's files, size, duration, start/end, message count and topics (type, count, QoS)."""
    size = sum(f.stat().st_size for f in bag.files)

    def stamp(ns: int) -> str:
        return f'{time.strftime("%b %d %Y %H:%M:%S", time.gmtime(ns // 10**9))}.{ns % 10**9:09d} ({ns // 10**9}.{ns % 10**9:09d})'

    w = max((len(t) for t in bag.topics), default=0)
    lines = [f'Files:             {", ".join(f.name for f in bag.files)}',
             f'Bag size:          {size / 2**20:.1f} MiB',
             'Storage id:        mcap',
             f'Duration:          {bag.duration_s:.9f}s',
             f'Start:             {stamp(bag.start_ns)}',
             f'End:               {stamp(bag.end_ns)}',
             f'Messages:          {bag.message_count}',
             f'Chunks:            {bag.chunk_count}']
    for i, (name, t) in enumerate(sorted(bag.topics.items())):
        qos = t.offered_qos[0] if t.offered_qos else {}
        q = f'{qos.get("reliability", "?")}/{qos.get("durability", "?")}' if qos else 'no QoS recorded'
        head = 'Topic information: ' if i == 0 else '                   '
        lines.append(f'{head}Topic: {name:<{w}} | Type: {t.msgtype} | Count: {t.message_count} | '
                     f'Serialization Format: {t.serialization_format} | QoS: {q}')
    losses = bag.losses
    if losses:  # what sam-record counted (a bag of another recorder does not say)
        lost = {t: v for t, v in sorted(losses.items()) if v.any}
        uncounted = sorted(t for t, v in losses.items() if not v.counted)
        if not lost:
            lines.append('Lost messages:     none')
        for i, (name, v) in enumerate(lost.items()):
            head = 'Lost messages:     ' if i == 0 else '                   '
            lines.append(f'{head}Topic: {name:<{w}} | Lost: {v.lost} (sequence gaps) | DDS lost: {v.dds_lost}')
        if uncounted:
            lines.append(f'Not counted:       {", ".join(uncounted)} (several publishers)')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m sam_bags.info', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', type=Path, help='bag directory (or .mcap file)')
    a = ap.parse_args(argv)
    try:
        print(format_info(Bag.open(a.bag)))
    except BagError as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
