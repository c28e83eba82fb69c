"""``sam-winch-commission``: check the EPOS4 drives on a CAN bus against what sam-winch-driver expects.

No ROS: it opens the bus, scans it (which node ids answer), and for every drive reads the
identity (0x1018), device type (0x1000), name and versions, supported modes (0x6502), every
object the driver relies on (present, readable, size, write access of the settings it writes),
the values the driver writes at start-up, the PDO mapping, the heartbeat (configured and heard),
the CiA 402 state and the error history (0x1003). It prints a report of what differs from what
the driver expects: a drive missing (with what to check: absent or unpowered, another node id,
another bit rate), CAN error frames on the bus, a missing object, a wrong mapping, a wrong
heartbeat, no CSP, a fault.

With --write it applies the driver's configuration (the same writes and PDO mapping as
sam-winch-driver at start-up) and checks again; with --write --save it also stores it in the
drives (0x1010:01 = "save"), so that they boot with it. Nothing is written otherwise, except that
the check writes the settings the driver writes back with the value it read, to check their
access (--no-access-probe skips that). Stop sam-winch-driver first: with a master heartbeat on
the bus --write is refused. The drives need not be enabled and are not moved.

The expected configuration is the driver's: pass the same values as its parameters
(e.g. --sync-period-s 0.002 for the robot's 500 Hz, sam_description/config/robot.params.yaml).

Exit status: 0 = every drive as the driver expects; 1 = differences (errors or warnings in the
report); 2 = the check could not run (bad arguments, the bus cannot be opened, a write refused).

Examples:

    sam-winch-commission                                   # SocketCAN can0, nodes 1 2 3
    sam-winch-commission --sync-period-s 0.002 --json     # machine-readable report
    sam-winch-commission --sync-period-s 0.002 --write --save
    sam-winch-commission --interface remote --channel ws://127.0.0.1:54701/
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

import can
from sam_node.can_bus import INTERFACES, CanBusError, open_can_bus
from sam_node.cli import plain_text

from .commission import ERROR, INFO, WARNING, CommissionError, CommissionReport, DriveReport, commission
from .config import DriverConfig
from .errors import WinchError

EXIT_OK, EXIT_DIFFERENCES, EXIT_FAILED = 0, 1, 2


def _parser(defaults: DriverConfig) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='sam-winch-commission', description=plain_text(__doc__.split('\n\n')[0]),
                                 epilog='\n\n'.join(__doc__.split('\n\n')[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    bus = ap.add_argument_group('bus')
    bus.add_argument('--interface', default='socketcan', choices=INTERFACES, help='python-can interface (socketcan)')
    bus.add_argument('--channel', default='can0', help='can0 / vcan0 (socketcan), GROUP:PORT (udp_multicast), '
                     'ws://127.0.0.1:PORT/ (remote) or a name (virtual) (can0)')
    bus.add_argument('--bitrate', type=int, default=defaults.bitrate,
                     help=f'bit rate of the bus [bit/s], for the report (SocketCAN\'s is set with ip link; '
                          f'{defaults.bitrate})')
    drv = ap.add_argument_group('the driver configuration to check against (its parameters of the same names)')
    drv.add_argument('--node-ids', type=int, nargs=3, default=list(defaults.node_ids), metavar='ID',
                     help=f'node ids of winch 1..3 ({" ".join(map(str, defaults.node_ids))})')
    drv.add_argument('--sync-period-s', type=float, default=defaults.sync_period_s,
                     help=f'SYNC period, 0x60C2 [s] ({defaults.sync_period_s})')
    drv.add_argument('--heartbeat-period-s', type=float, default=defaults.heartbeat_period_s,
                     help=f'producer heartbeat, 0x1017 [s] ({defaults.heartbeat_period_s})')
    drv.add_argument('--heartbeat-timeout-s', type=float, default=defaults.heartbeat_timeout_s,
                     help=f'consumer heartbeat of the master, 0x1016 [s] ({defaults.heartbeat_timeout_s})')
    drv.add_argument('--tpdo2-divider', type=int, default=defaults.tpdo2_divider,
                     help=f'TPDO2 every n-th SYNC ({defaults.tpdo2_divider})')
    drv.add_argument('--following-error-window', type=int, default=defaults.following_error_window,
                     help=f'0x6065 [inc] ({defaults.following_error_window})')
    drv.add_argument('--master-node-id', type=int, default=defaults.master_node_id,
                     help=f'node id of the master\'s heartbeat ({defaults.master_node_id})')
    act = ap.add_argument_group('actions and output')
    act.add_argument('--write', action='store_true', help="apply the driver's configuration, then check again")
    act.add_argument('--save', action='store_true', help='with --write: store it in the drives (0x1010 "save")')
    act.add_argument('--no-access-probe', action='store_true',
                     help='do not write back the settings to check their write access (read only)')
    act.add_argument('--listen-s', type=float, default=1.0, help='listen for answers and heartbeats [s] (1.0)')
    act.add_argument('--sdo-timeout', type=float, default=0.3, help='per SDO request [s] (0.3)')
    act.add_argument('--json', action='store_true', help='print the report as JSON')
    act.add_argument('--log-level', default='WARNING', choices=('DEBUG', 'INFO', 'WARNING', 'ERROR'))
    return ap


def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """The python-can bus (``sam_node.can_bus``); WinchError with a hint when it cannot be opened."""
    try:
        return open_can_bus(interface, channel, bitrate=bitrate)
    except CanBusError as exc:
        raise WinchError(str(exc)) from exc


def _hex(v: int | None, width: int = 8) -> str:
    return '-' if v is None else f'0x{v:0{width}X}'


def _drive_text(d: DriveReport) -> list[str]:
    head = f'node {d.node_id}' + (f' ({d.name})' if d.name else ' (not expected by the driver)')
    if not d.answers_sdo:
        return [f'{head}: no SDO answer' + (f'; NMT {d.nmt_state} by its heartbeat' if d.nmt_state != 'LOST' else '')]
    modes = '-' if d.supported_modes is None else f'0x{d.supported_modes:08X}'
    hb = '-' if d.heartbeat_ms is None else f'{d.heartbeat_ms} ms'
    heard = '' if d.heartbeat_measured_ms is None else f', heard every {d.heartbeat_measured_ms:g} ms'
    lines = [
        (f'{head}: {d.device_name or "?"}, NMT {d.nmt_state}, CiA 402 {d.state or "?"}, '
         f'error code {_hex(d.error_code, 4)}'),
        (f'  identity: vendor {_hex(d.vendor_id)}, product {_hex(d.product_code)}, revision {_hex(d.revision)} '
         f'(firmware {d.firmware_version or "-"}), serial {_hex(d.serial)}'),
        f'  device type {_hex(d.device_type)}, supported modes {modes}',
    ]
    lacking = {m.split(' ')[0] for m in d.versions_missing}
    versions = [f'{key} {what} {value!r}' for key, what, value in (('0x1009', 'hardware version', d.hardware_version),
                                                                    ('0x100A', 'software version', d.software_version))
                if key not in lacking] + d.versions_missing
    lines += [f'  versions: {"; ".join(versions)}' + ('; the firmware version is the revision\'s (above)'
                                                       if d.versions_missing else ''),
              f'  heartbeat 0x1017 {hb}{heard}']
    if d.objects:
        bad = [o for o in d.objects if not (o.present and o.size_ok) or o.writable is False]
        probed = sum(o.write_checked for o in d.objects)
        lines.append(f'  objects the driver relies on: {len(d.objects)} checked, {len(bad)} wrong'
                     + (f', write access of {probed} checked' if probed else ''))
    for s in d.settings:
        mark = 'ok' if s['ok'] else 'differs'
        hexed = s['key'] in ('0x1005:00', '0x1016:01')  # a COB-ID, an id and a time

        def show(v: int | None, hexed: bool = hexed) -> str:
            return '-' if v is None else f'0x{v:X}' if hexed else str(v)
        lines.append(f'    {s["key"]} {s["name"]}: {show(s["actual"])} (driver: {show(s["expected"])}) {mark}')
    for p in d.pdos:
        state = f'0x{p.cob_id:03X} {"valid" if p.valid else "not valid"} type {p.trans_type}' \
            if p.cob_id is not None else 'unreadable'
        lines.append(f'    {p.name}: {state}: {" ".join(p.entries) or "-"} '
                     f'{"ok" if p.matches else "(driver: " + p.expected + ")"}')
    lines.append('  error history 0x1003: ' + (', '.join(d.error_history) if d.error_history else 'empty'))
    for w in d.written:
        lines.append(f'  written: {w}')
    return lines


def format_report(rep: CommissionReport) -> str:
    """The report as text for a terminal."""
    ids = ', '.join(map(str, rep.answering_node_ids)) or 'none'
    out = [(f'CAN {rep.interface} {rep.channel} ({rep.bitrate} bit/s): the driver expects nodes '
            f'{", ".join(map(str, rep.expected_node_ids))}; answering: {ids}'), '']
    for d in rep.drives:
        out += [*_drive_text(d), '']
    labels = {ERROR: 'ERROR  ', WARNING: 'WARNING', INFO: 'info   '}
    for sev in (ERROR, WARNING, INFO):
        for f in rep.of(sev):
            where = 'bus' if f.node_id is None else f'node {f.node_id}'
            out.append(f'{labels[sev]} {where}: {f.message}')
    n_err, n_warn = len(rep.of(ERROR)), len(rep.of(WARNING))
    done = ' (written' + (' and stored' if rep.saved else ', not stored') + ')' if rep.wrote else ''
    verdict = 'every drive as the driver expects' if rep.ok else f'{n_err} error(s), {n_warn} warning(s)'
    out += ['', f'result: {verdict}{done}']
    return '\n'.join(out)


def main(argv: Sequence[str] | None = None) -> int:
    defaults = DriverConfig.from_sam_config()
    ap = _parser(defaults)
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level, format='%(levelname)s %(name)s: %(message)s')
    if args.log_level != 'DEBUG':  # its SDO timeouts are in the report ('no SDO answer')
        logging.getLogger('canopen.sdo.client').setLevel(logging.CRITICAL)
    if args.save and not args.write:
        ap.error('--save stores what --write applies: use --write --save')
    if not 0.1 <= args.listen_s <= 60.0:
        ap.error('--listen-s: 0.1..60 s')
    if not 0.01 <= args.sdo_timeout <= 10.0:
        ap.error('--sdo-timeout: 0.01..10 s')
    try:
        cfg = DriverConfig.from_sam_config(
            node_ids=tuple(args.node_ids), bitrate=args.bitrate, sync_period_s=args.sync_period_s,
            heartbeat_period_s=args.heartbeat_period_s, heartbeat_timeout_s=args.heartbeat_timeout_s,
            tpdo2_divider=args.tpdo2_divider, following_error_window=args.following_error_window,
            master_node_id=args.master_node_id).validate()
    except WinchError as exc:
        ap.error(str(exc))
    try:
        bus = open_bus(args.interface, args.channel, args.bitrate)
        rep = commission(bus, cfg, interface=args.interface, channel=args.channel, write=args.write,
                         save=args.save, probe_access=not args.no_access_probe, listen_s=args.listen_s,
                         sdo_timeout=args.sdo_timeout)
    except (CommissionError, WinchError) as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return EXIT_FAILED
    print(json.dumps(rep.to_dict(), indent=2) if args.json else format_report(rep))
    return EXIT_OK if rep.ok else EXIT_DIFFERENCES


if __name__ == '__main__':
    sys.exit(main())
