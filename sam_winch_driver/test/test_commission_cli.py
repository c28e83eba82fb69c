"""``sam-winch-commission`` (sam_winch_driver.commission_cli): help, exit status, text and JSON
reports, --write --save, against the emulated EPOS4 drives on an in-process virtual bus."""

from __future__ import annotations

import json
import subprocess
import uuid
from collections.abc import Iterator

import pytest
from sam_node.testing import venv_bin
from sam_winch_driver.commission_cli import EXIT_DIFFERENCES, EXIT_FAILED, EXIT_OK, main

epos4 = pytest.importorskip('sam_sim.epos4')
pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def channel() -> Iterator[str]:
    ch = f'cli-{uuid.uuid4().hex[:8]}'
    with epos4.Epos4Bank.open(interface='virtual', channel=ch) as bank:
        bank.start_realtime(1e-3)
        yield ch


def run(channel: str, *extra: str) -> list[str]:
    return ['--interface', 'virtual', '--channel', channel, '--listen-s', '0.5', *extra]


def test_help_is_the_entry_points_and_describes_the_report() -> None:
    r = subprocess.run([str(venv_bin('sam-winch-commission')), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('usage: sam-winch-commission')
    for word in ('--write', '--save', '--json', 'Exit status', '0x1018', '0x1003', 'node id'):
        assert word in r.stdout, word


def test_text_report_then_write_save_then_clean(channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(run(channel)) == EXIT_DIFFERENCES
    out = capsys.readouterr().out
    assert 'the driver expects nodes 1, 2, 3; answering: 1, 2, 3' in out
    assert 'node 1 (winch_1): EPOS4' in out and 'WARNING node 2: TPDO3 is valid' in out
    # the objects tried for the versions, and that the drive has none of them (no bare '-')
    assert ('  versions: 0x1009 hardware version: the drive does not have it (SDO abort 0x06020000' in out
            and '; 0x100A software version: the drive does not have it' in out)
    assert 'result: 0 error(s), 30 warning(s)' in out  # fresh drives: 3 x (0x1017, 0x1016, the 8 PDOs)
    assert main(run(channel, '--write', '--save')) == EXIT_OK
    out = capsys.readouterr().out
    assert 'written: 0x1010:01 store parameters = "save"' in out
    assert out.rstrip().endswith('result: every drive as the driver expects (written and stored)')
    assert main(run(channel, '--json')) == EXIT_OK
    report = json.loads(capsys.readouterr().out)
    assert report['ok'] is True and report['errors'] == 0 and report['answering_node_ids'] == [1, 2, 3]
    assert [d['heartbeat_ms'] for d in report['drives']] == [100, 100, 100]


def test_json_report_names_each_finding(channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(run(channel, '--json', '--node-ids', '1', '2', '4')) == EXIT_DIFFERENCES
    report = json.loads(capsys.readouterr().out)
    assert report['ok'] is False and report['expected_node_ids'] == [1, 2, 4]
    by_node = {(f['node_id'], f['check'], f['severity']) for f in report['findings']}
    assert (4, 'node id', 'error') in by_node and (3, 'node id', 'error') in by_node


def test_driver_settings_from_the_command_line(channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(run(channel, '--sync-period-s', '0.002', '--write')) == EXIT_OK
    capsys.readouterr()
    assert main(run(channel, '--json')) == EXIT_DIFFERENCES  # checked against 1 ms: 0x60C2 differs
    report = json.loads(capsys.readouterr().out)
    assert {f['message'].split(' ')[0] for f in report['findings']} == {'0x60C2:01'}


def test_bad_use_exits_2_with_one_line(channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(run(channel, '--save'))
    assert info.value.code == EXIT_FAILED and '--write --save' in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(run(channel, '--sync-period-s', '0.5'))
    assert info.value.code == EXIT_FAILED and 'sync_period_s' in capsys.readouterr().err
    assert main(['--interface', 'remote', '--channel', 'ws://127.0.0.1:1/']) == EXIT_FAILED
    err = capsys.readouterr().err
    assert err.startswith('ERROR: cannot open CAN remote channel') and 'sam-can-hub' in err
