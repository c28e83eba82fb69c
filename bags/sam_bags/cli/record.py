"""``sam-record``: record topics to a rosbag2 MCAP bag with raw (serialized) subscriptions.

    sam-record                              # every topic under /sam (the recorder's namespace)
    sam-record /sam/winch/joint_states /sam/joy -o run1 --compression zstd
    sam-record --ros-args -r __ns:=/sam2    # every topic under /sam2
    sam-record -a --max-bag-duration 60      # everything, a new .mcap file every minute
    sam-record --recover run1                # after a crash / kill -9: rewrite summary + metadata.yaml

Topics appearing while recording are picked up (the graph is polled every
``--discovery-interval`` s). Each subscription uses a QoS adapted to what its publishers offer
(reliable only if they all are), and the offered profiles are stored in the bag.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from sam_node.cli import plain_text

from ..layout import COMPRESSIONS, DEFAULT_CHUNK_INTERVAL_S, DEFAULT_CHUNK_SIZE
from ..recovery import recover
from ..writer import BagWriter
from ..errors import BagError
from ..recorder import Recording
from .record_node import TopicSelector, _make_node, _Taker

#: The writer thread takes every subscription's waiting messages this often [s] (the middleware's
#: queues hold them meanwhile). Receive times come from the middleware, so they are not delayed.
DEFAULT_BATCH_WINDOW_S = 0.01


def record_command(topics: Sequence[str] = (), *, output: Path | None = None, all_topics: bool = False,
                   include_regex: str | None = None, exclude_regex: str | None = None,
                   compression: str = 'none', chunk_size: int = DEFAULT_CHUNK_SIZE,
                   chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S, max_bag_size: int = 0,
                   max_bag_duration_s: float = 0.0, discovery_interval_s: float = 0.5, qos_depth: int = 1000,
                   duration_s: float = 0.0, status_interval_s: float = 1.0, quiet: bool = False,
                   batch_window_s: float = DEFAULT_BATCH_WINDOW_S, ros_args: Sequence[str] | None = None,
                   out: Callable[[str], None] | None = None) -> int:
    """Record until Ctrl-C / SIGTERM (or ``duration_s``); return the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sam_node.cli import init_ros, spin_node

    tty = sys.stdout.isatty()
    status_shown = [False]

    def _print(s: str) -> None:
        # on a terminal the status line updates in place; in a log every status is a line
        if tty and s.startswith('[sam-record] ') and ' msgs (' in s:
            print('\r' + s[:shutil.get_terminal_size().columns - 1] + '\x1b[K', end='', flush=True)
            status_shown[0] = True
            return
        if status_shown[0]:
            print()
            status_shown[0] = False
        print(s, flush=True)

    emit = out or _print
    if output is None:
        output = Path(time.strftime('sam_bag_%Y_%m_%d-%H_%M_%S'))
    if qos_depth < 1 or discovery_interval_s <= 0 or status_interval_s <= 0 or not 0.001 <= batch_window_s <= 0.1:
        print('ERROR: --qos-depth must be >= 1, --discovery-interval and --status-interval > 0 s, '
              '--batch-window in [0.001, 0.1] s', file=sys.stderr)
        return 1
    try:
        selector = TopicSelector(topics, all_topics=all_topics, include_regex=include_regex,
                                 exclude_regex=exclude_regex)
        writer = BagWriter(output, compression=compression, chunk_size=chunk_size, chunk_interval_s=chunk_interval_s,
                           max_file_size=max_bag_size, max_file_duration_s=max_bag_duration_s,
                           custom_data={'recorder': 'sam-record', 'topics': selector.describe()})
    except (BagError, re.error) as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    recording = Recording(writer, poll_interval_s=batch_window_s)
    taker = _Taker(recording.put, recording.mark)
    recording.pull = taker
    # Ctrl-C / SIGTERM end the spin and never raise (sam_node.cli.init_ros, interrupt=False),
    # and the subscriptions are emptied into the bag before the node goes (rclpy's own handler
    # would shut the context down first, and their last messages with it)
    init_ros(ros_args, interrupt=False)
    node = None
    rc = 0
    try:
        node = _make_node(recording, taker, selector, discovery_s=discovery_interval_s, depth=qos_depth,
                          status_s=status_interval_s, quiet=quiet, duration_s=duration_s, out=emit)
        writer.custom_data['topics'] = selector.describe()  # the node's namespace is known now
        recording.start()
        if not quiet:
            emit(f'[sam-record] writing {output}/ ({selector.describe()}; compression {compression}, '
                 f'chunks <= {chunk_size} B or {chunk_interval_s} s)')
        # rclpy's Python executor: it honours the callback group of the recorded subscriptions,
        # which it never runs (their messages are taken by the recording, record_node._PolledGroup)
        recorder = node
        spin_node(recorder, until=lambda: recorder.done, executor=SingleThreadedExecutor(context=recorder.context))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if node is not None:
                node.take_lost_events()
            recording.stop()  # takes what is still in the subscriptions, then closes the bag
        except Exception as exc:  # noqa: BLE001 - one clear line, non-zero exit
            print(f'ERROR: writing {output} failed: {exc}', file=sys.stderr)
            rc = 1
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if rc == 0 and not quiet:
        st = recording.status()
        emit(f'[sam-record] closed {output}/: {st.written} messages on {len(st.topics)} topics, '
             f'{st.bytes_written / 1e6:.2f} MB in {len(writer.files)} file(s)')
        for t in st.topics:
            if not t.counted:
                emit(f'[sam-record] note: {t.name} had several publishers: its gaps could not be counted')
        never = sorted(selector.topics - {t.name for t in st.topics})
        if never:
            emit(f'[sam-record] WARNING: never saw a publisher on {", ".join(never)}')
    for t in recording.status().topics if rc == 0 else ():
        if t.total_lost:  # on stderr, --quiet or not
            print(f'[sam-record] WARNING: {t.name}: {t.total_lost} messages sent and not recorded '
                  '(the publisher dropped them: a keep-last writer does not wait for a slow recorder; '
                  'on a best-effort topic raise --qos-depth, or lower --batch-window)', file=sys.stderr)
    return rc


def recover_command(path: Path) -> int:
    """``sam-record --recover DIR``: make a bag of a killed recorder readable again."""
    try:
        report = recover(path)
    except BagError as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    print(report)
    return 0


def _size(text: str) -> int:
    m = re.fullmatch(r'\s*(\d+(?:\.\d+)?)\s*([kKmMgG]?)i?[bB]?\s*', text)
    if not m:
        msg = f'not a size: {text!r} (e.g. 768K, 100M, 2G)'
        raise argparse.ArgumentTypeError(msg)
    return int(float(m.group(1)) * {'': 1, 'k': 2**10, 'm': 2**20, 'g': 2**30}[m.group(2).lower()])


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='sam-record', description=plain_text(__doc__.split('\n\n')[0]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=plain_text(__doc__.split('\n\n', 1)[1]))
    ap.add_argument('topics', nargs='*', help="topics to record (default: every topic under the recorder's "
                    'namespace, /sam unless moved with --ros-args -r __ns:=/sam2)')
    ap.add_argument('-o', '--output', type=Path, help='bag directory to create (default: sam_bag_<date>-<time>)')
    ap.add_argument('-a', '--all', action='store_true', help='record every topic (except /rosout, /parameter_events)')
    ap.add_argument('-e', '--regex', dest='include_regex', help='record topics matching this regular expression')
    ap.add_argument('-x', '--exclude', dest='exclude_regex', help='do not record topics matching this expression')
    ap.add_argument('--compression', choices=COMPRESSIONS, default='none', help='MCAP chunk compression')
    ap.add_argument('--chunk-size', type=_size, default=DEFAULT_CHUNK_SIZE,
                    help=f'close a chunk at this size [B, default {DEFAULT_CHUNK_SIZE}]')
    ap.add_argument('--chunk-interval', type=float, default=DEFAULT_CHUNK_INTERVAL_S, metavar='S',
                    help='... or when it is this old [s]: a kill -9 loses at most this much (default %(default)s)')
    ap.add_argument('-b', '--max-bag-size', type=_size, default=0, help='split: new .mcap file at this size [B]')
    ap.add_argument('-d', '--max-bag-duration', type=float, default=0.0, metavar='S',
                    help='split: new .mcap file after this many seconds')
    ap.add_argument('--discovery-interval', type=float, default=0.5, metavar='S',
                    help='poll the ROS graph for new topics this often [s] (default %(default)s)')
    ap.add_argument('--qos-depth', type=int, default=1000, help='keep-last depth of best-effort subscriptions; reliable ones keep all (default %(default)s)')
    ap.add_argument('--batch-window', type=float, default=DEFAULT_BATCH_WINDOW_S, metavar='S',
                    help='take every subscription\'s waiting messages this often [s], 0.001-0.1 (CPU vs the '
                         'middleware queues\' depth; receive times are unaffected; default %(default)s)')
    ap.add_argument('--duration', type=float, default=0.0, metavar='S', help='stop after this many seconds')
    ap.add_argument('--status-interval', type=float, default=1.0, metavar='S', help='status line period [s]')
    ap.add_argument('-q', '--quiet', action='store_true', help='no status line')
    ap.add_argument('--recover', type=Path, metavar='DIR',
                    help='do not record: rewrite the summary and metadata.yaml of a bag left by a killed recorder')
    return ap


def main(argv: list[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    full = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(full)[1:])
    if args.recover is not None:
        return recover_command(args.recover)
    return record_command(args.topics, output=args.output, all_topics=args.all, include_regex=args.include_regex,
                          exclude_regex=args.exclude_regex, compression=args.compression, chunk_size=args.chunk_size,
                          chunk_interval_s=args.chunk_interval, max_bag_size=args.max_bag_size,
                          max_bag_duration_s=args.max_bag_duration, discovery_interval_s=args.discovery_interval,
                          qos_depth=args.qos_depth, duration_s=args.duration, status_interval_s=args.status_interval,
                          quiet=args.quiet, batch_window_s=args.batch_window, ros_args=full)


if __name__ == '__main__':
    sys.exit(main())
