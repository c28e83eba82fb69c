"""``sam-replay``: publish a bag with its original timing.

    sam-replay run1                                   # every topic, real time
    sam-replay run1 --rate 2 --topics /sam/joy        # one topic, twice as fast
    sam-replay run1 --start-offset 10 --loop --clock  # skip 10 s, loop, publish /clock (100 Hz)
    sam-replay bags/samples/pick_and_place_joy        # /sam/joy: the sam-teleop under /sam
    sam-replay bags/samples/pick_and_place_joy --remap /sam/joy:=/sam2/joy   # the robot under /sam2
    sam-replay old_bag --remap /joy:=/sam/joy         # a Joy stream recorded on the global /joy
    sam-replay joy_bag --start-at 2 --lead 1 --restamp --ros-args -p use_sim_time:=true
                                       # on a simulation's clock: the bag from t = 2 s, each message
                                       # 1 s ahead, stamped with its play time (deterministic consumers)

Messages are published as the recorded CDR bytes (no deserialisation). rclpy needs the
generated Python class of each type to create a publisher: sam_msgs and common_interfaces
are installed; a type whose package is not installed is reported by name and refused
(``--skip-unknown`` plays the other topics). The QoS of each publisher is the one recorded
(reliability, durability), with a deep keep-last queue. ``--restamp`` is the exception: the
messages with a std_msgs/Header are deserialised to set their stamp to the play time.

The topics keep the names they were recorded with (absolute: ``-r __ns:=`` does not move them);
``--remap FROM:=TO`` moves one, e.g. a robot's stream to another robot's namespace. On simulation
time the node follows ``/clock``, or where ``--ros-args -r /clock:=/sam2/clock`` remaps it.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from sam_node.cli import plain_text

from ..reader import Bag
from ..errors import BagError, TopicNotFoundError, UnknownTypeError
from ..player import Player
from ..qos import adapted_profile


def select_topics(bag: Bag, *, topics: Sequence[str] | None = None, exclude: Sequence[str] = (),
                  regex: str | None = None, exclude_regex: str | None = None) -> list[str]:
    """The bag topics to play, in name order; TopicNotFoundError for an asked topic the bag lacks."""
    names = sorted(bag.topics)
    if topics:
        bag.require(topics)
        names = [t for t in names if t in set(topics)]
    if regex:
        rx = re.compile(regex)
        names = [t for t in names if rx.search(t)]
    missing_ex = [t for t in exclude if t not in bag.topics]
    if missing_ex:
        raise TopicNotFoundError(missing_ex, sorted(bag.topics))
    names = [t for t in names if t not in set(exclude)]
    if exclude_regex:
        rx = re.compile(exclude_regex)
        names = [t for t in names if not rx.search(t)]
    return names


def parse_remaps(remaps: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for r in remaps:
        if ':=' not in r:
            msg = f'remapping {r!r} is not of the form FROM:=TO'
            raise BagError(msg)
        a, b = r.split(':=', 1)
        out[a if a.startswith('/') else '/' + a] = b if b.startswith('/') else '/' + b
    return out


def replay_command(bag_path: Path, *, rate: float = 1.0, start_offset_s: float = 0.0, loop: bool = False,
                   topics: Sequence[str] | None = None, exclude: Sequence[str] = (), regex: str | None = None,
                   exclude_regex: str | None = None, remap: Sequence[str] = (), clock_hz: float = 0.0,
                   delay_s: float = 0.0, wait_for_subscribers_s: float = 0.0, qos_depth: int = 1000,
                   skip_unknown: bool = False, quiet: bool = False, ros_args: Sequence[str] | None = None,
                   start_at_s: float | None = None, lead_s: float = 0.0, restamp: bool = False) -> int:
    """Play ``bag_path``; return the exit code (1 with one ``ERROR:`` line on bad input)."""
    def err(msg: str) -> int:
        print(f'ERROR: {msg}', file=sys.stderr, flush=True)
        return 1

    if not rate > 0:
        return err(f'--rate must be > 0, got {rate}')
    if start_offset_s < 0 or delay_s < 0 or clock_hz < 0 or wait_for_subscribers_s < 0 or qos_depth < 1:
        return err('--start-offset, --delay, --clock and --wait-for-subscribers must be >= 0, --qos-depth >= 1')
    if not (0.0 <= lead_s <= 10.0) or (start_at_s is not None and not start_at_s >= 0.0):
        return err(f'--lead must be in [0, 10] s and --start-at >= 0 s, got {lead_s}, {start_at_s}')
    if (lead_s > 0 or start_at_s is not None) and clock_hz > 0:
        return err('--lead and --start-at play on the ROS clock of a simulation: not with --clock')
    if start_at_s is not None and loop:
        return err('--start-at plays one pass: not with --loop')
    try:
        bag = Bag.open(bag_path)
        names = select_topics(bag, topics=topics, exclude=exclude, regex=regex, exclude_regex=exclude_regex)
        remaps = parse_remaps(remap)
        if start_offset_s > bag.duration_s:
            return err(f'--start-offset {start_offset_s} s is past the end of the bag ({bag.duration_s:.3f} s)')
        if not names:
            return err(f'no topic of {bag_path} left to play after the filters')
        from ..ros import message_class

        classes = {}
        for t in names:
            try:
                classes[t] = message_class(bag.topics[t].msgtype)
            except UnknownTypeError as exc:
                if not skip_unknown:
                    raise UnknownTypeError(bag.topics[t].msgtype,
                                           f'cannot be published on {t}: {exc.args[0].split(": ", 1)[1]} '
                                           '(--skip-unknown plays the other topics)') from exc
                print(f'WARNING: skipping {t}: {exc}', file=sys.stderr)
        names = [t for t in names if t in classes]
        if not names:
            return err('no topic left to play (every type is unknown)')
    except (BagError, re.error) as exc:
        return err(str(exc))

    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException

    from ..ros import qos_from_dict

    from sam_node.cli import init_ros, release

    init_ros(ros_args)
    node = rclpy.create_node('sam_replay')
    player: Player | None = None
    spinner: threading.Thread | None = None
    executor = None
    spinning = threading.Event()
    try:
        play_clock = None
        if node.get_parameter('use_sim_time').value:
            # simulated time: play on the node's ROS time (/clock), received by an executor thread
            # (the stack's: rclpy's C++ EventsExecutor, a /clock wake-up per simulation step costs
            # rclpy's Python executor several times more)
            from sam_node.cli import make_executor

            executor = make_executor()
            executor.add_node(node)

            def spin() -> None:
                try:
                    while rclpy.ok() and not spinning.is_set():
                        executor.spin_once(timeout_sec=0.05)
                except Exception as exc:  # noqa: BLE001 - shutdown under a spin: the playback ends anyway
                    if rclpy.ok() and not spinning.is_set():
                        print(f'WARNING: sam-replay: the clock executor stopped: {exc}', file=sys.stderr, flush=True)

            spinner = threading.Thread(target=spin, name='sam-replay-clock', daemon=True)
            spinner.start()
            deadline = time.monotonic() + 30.0
            # the first /clock; with --start-at the player waits for its time anyway (a simulation
            # paused at t = 0 publishes /clock = 0, indistinguishable from none)
            while start_at_s is None and node.get_clock().now().nanoseconds == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            if start_at_s is None and node.get_clock().now().nanoseconds == 0:
                return err('use_sim_time is set but no /clock arrived within 30 s')

            def play_clock() -> float:
                return node.get_clock().now().nanoseconds * 1e-9

        pubs = {}
        from sam_node.sent import CountedPublisher, sent_values

        for t in names:
            info = bag.topics[t]
            prof = adapted_profile(info.offered_qos, depth=qos_depth) if info.offered_qos else None
            qos = qos_from_dict(prof, depth=qos_depth) if prof else qos_from_dict({}, depth=qos_depth)
            try:
                pubs[t] = node.create_publisher(classes[t], remaps.get(t, t), qos, publisher_class=CountedPublisher)
            except Exception as exc:  # noqa: BLE001 - e.g. an invalid remapped name: one clear line
                return err(f'cannot publish {t} as {remaps.get(t, t)}: {exc}'.replace('\n', ' '))
            if not quiet:
                print(f'[sam-replay] {t} -> {remaps.get(t, t)} [{info.msgtype}] {info.message_count} msgs',
                      flush=True)
        clock_pub = None
        if clock_hz > 0:
            from rclpy.qos import QoSProfile
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, '/clock', QoSProfile(depth=10))
            clock_msg = Clock()

            def publish_clock(ns: int) -> None:
                clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(ns, 1_000_000_000)
                clock_pub.publish(clock_msg)
        if wait_for_subscribers_s > 0:
            deadline = time.monotonic() + wait_for_subscribers_s
            while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs.values()):
                time.sleep(0.02)
            lonely = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
            if lonely and not quiet:
                print(f'[sam-replay] no subscriber after {wait_for_subscribers_s} s on: {", ".join(lonely)}',
                      flush=True)
        if delay_s > 0:
            time.sleep(delay_s)

        def publish(topic: str, data: bytes) -> None:
            pubs[topic].publish(data)

        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        diag_pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)

        def progress(t_ns: int, n: int) -> None:
            """About once per second: the progress line and the player on /diagnostics."""
            played = (t_ns - bag.start_ns) * 1e-9
            if not quiet:
                print(f'[sam-replay] {played:8.2f} / {bag.duration_s:.2f} s  {n} msgs', flush=True)
            st = DiagnosticStatus(name='sam_replay: bag player', hardware_id='sam', level=DiagnosticStatus.OK,
                                  message=f'playing {bag_path.name} x{rate:g}')
            values = {'bag_time_s': f'{played:.3f}', 'bag_duration_s': f'{bag.duration_s:.3f}',
                      'messages_published': n, 'topics': len(pubs), 'rate': rate, 'loop': loop}
            st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()] + sent_values(node)
            arr = DiagnosticArray(status=[st])
            arr.header.stamp = node.get_clock().now().to_msg()
            diag_pub.publish(arr)

        if start_at_s is not None and play_clock is None:
            return err('--start-at is a time of the ROS clock: run with --ros-args -p use_sim_time:=true')
        restamper = _restamper(classes) if restamp else None
        player = Player(bag, names, publish, rate=rate, start_offset_s=start_offset_s, loop=loop,
                        clock_hz=clock_hz, publish_clock=publish_clock if clock_pub is not None else None,
                        on_progress=progress, clock=play_clock, play_at=start_at_s, lead_s=lead_s,
                        restamp=restamper)
        if not quiet:
            print(f'[sam-replay] playing {bag_path} ({bag.duration_s - start_offset_s:.2f} s at x{rate:g}'
                  f'{", looping" if loop else ""})', flush=True)
        # SIGTERM stops playback cleanly too (SIGINT raises KeyboardInterrupt here, cli.init_ros)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda *_: player.stop() if player else None)
        stats = player.run()
        # Reliable subscribers must get the tail of the stream before the publishers go away:
        # destroying a publisher drops what DDS has not delivered yet.
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=2.0))
        if not quiet:
            print(f'[sam-replay] done: {stats.total} messages'
                  f'{f", {stats.clock_ticks} /clock ticks" if clock_hz else ""}', flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        spinning.set()
        if spinner is not None:
            spinner.join(timeout=2.0)
            if not spinner.is_alive():  # the EventsExecutor lets go of the node's entities first
                release(executor, node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _restamper(classes: dict[str, Any]) -> Callable[[str, bytes, int], bytes]:
    """``restamp(topic, cdr, t_ns)``: the message with its ``header.stamp`` set to ``t_ns`` (topics
    without a std_msgs/Header first field unchanged), through rclpy's own (de)serializer."""
    from rclpy.serialization import deserialize_message, serialize_message

    stamped = {t for t, c in classes.items() if 'header' in c.get_fields_and_field_types()
               and c.get_fields_and_field_types()['header'] == 'std_msgs/Header'}

    def restamp(topic: str, data: bytes, t_ns: int) -> bytes:
        if topic not in stamped:
            return data
        msg = deserialize_message(data, classes[topic])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        return serialize_message(msg)

    return restamp


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='sam-replay', description=plain_text(__doc__.split('\n\n')[0]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=plain_text(__doc__.split('\n\n', 1)[1]))
    ap.add_argument('bag', type=Path, help='bag directory (or .mcap file)')
    ap.add_argument('-r', '--rate', type=float, default=1.0, help='speed factor (default %(default)s)')
    ap.add_argument('--start-offset', type=float, default=0.0, metavar='S', help='skip the first S seconds')
    ap.add_argument('-l', '--loop', action='store_true', help='play again at the end, until Ctrl-C')
    ap.add_argument('--topics', nargs='+', help='play only these topics')
    ap.add_argument('--exclude', nargs='+', default=[], help='do not play these topics')
    ap.add_argument('-e', '--regex', help='play only topics matching this regular expression')
    ap.add_argument('-x', '--exclude-regex', help='do not play topics matching this regular expression')
    ap.add_argument('-m', '--remap', nargs='+', default=[], metavar='FROM:=TO', help='publish topic FROM on TO')
    ap.add_argument('--clock', nargs='?', type=float, const=100.0, default=0.0, metavar='HZ',
                    help='publish /clock with the bag time (default 100 Hz when given)')
    ap.add_argument('-d', '--delay', type=float, default=0.0, metavar='S', help='wait S seconds before playing')
    ap.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                    help='before playing, wait up to S seconds for a subscriber on every topic')
    ap.add_argument('--start-at', type=float, default=None, metavar='T',
                    help='with use_sim_time: play the bag\'s start at time T [s] of the ROS clock (a fixed place '
                         'in a simulation, whenever this process got going)')
    ap.add_argument('--lead', type=float, default=0.0, metavar='S',
                    help='publish each message S seconds before its play time, in [0, 10] (for consumers that '
                         'apply messages at their stamps; with --restamp)')
    ap.add_argument('--restamp', action='store_true',
                    help='set each message\'s header stamp to its play time on the playback clock')
    ap.add_argument('--qos-depth', type=int, default=1000, help='publisher queue depth (default %(default)s)')
    ap.add_argument('--skip-unknown', action='store_true', help='skip topics whose type is not installed')
    ap.add_argument('-q', '--quiet', action='store_true', help='no progress output')
    return ap


_PROTECT = '=>__sam_remap__=>'


def _protect_remaps(argv: list[str]) -> list[str]:
    """Hide ``FROM:=TO`` values outside ``--ros-args`` sections from rcl.

    rcl still honours the deprecated ``name:=value`` remapping syntax anywhere on the command
    line, so ``remove_ros_args`` would swallow the values of our own ``--remap FROM:=TO``.
    """
    out, in_ros = [], False
    for a in argv:
        if a == '--ros-args':
            in_ros = True
        elif a == '--' and in_ros:
            in_ros = False
        out.append(a.replace(':=', _PROTECT) if not in_ros and ':=' in a else a)
    return out


def main(argv: list[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    full = _protect_remaps(list(sys.argv if argv is None else argv))
    own = [x.replace(_PROTECT, ':=') for x in remove_ros_args(full)[1:]]
    a = build_parser().parse_args(own)
    return replay_command(a.bag, rate=a.rate, start_offset_s=a.start_offset, loop=a.loop, topics=a.topics,
                          exclude=a.exclude, regex=a.regex, exclude_regex=a.exclude_regex, remap=a.remap,
                          clock_hz=a.clock, delay_s=a.delay, wait_for_subscribers_s=a.wait_for_subscribers,
                          qos_depth=a.qos_depth, skip_unknown=a.skip_unknown, quiet=a.quiet, ros_args=full,
                          start_at_s=a.start_at, lead_s=a.lead, restamp=a.restamp)


if __name__ == '__main__':
    sys.exit(main())
