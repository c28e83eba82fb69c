"""The per-deployment params files load, and every key is a parameter the node really declares."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

CONFIG = Path(__file__).resolve().parent.parent / 'sam_description' / 'config'
FILES = ['sim.params.yaml', 'robot.params.yaml']


def _node(fqn: str, ctx):
    if fqn == '/sam/sam_wbc':
        from sam_wbc.wbc_node import WbcNode
        return WbcNode(context=ctx)
    if fqn == '/sam/sam_admittance':
        from sam_admittance.node import AdmittanceNode
        return AdmittanceNode(context=ctx)
    return None


@pytest.mark.ros
@pytest.mark.parametrize('name', FILES)
def test_params_file_is_applied(name: str) -> None:
    import rclpy
    from rclpy.context import Context

    path = CONFIG / name
    data = yaml.safe_load(path.read_text())
    assert data, name
    ctx = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=ctx)
    try:
        for fqn, body in data.items():
            params = body['ros__parameters']
            node = _node(fqn, ctx)
            if node is None:  # nodes that need a bus or a device: check the names against their sources
                continue
            try:
                assert node.get_fully_qualified_name() == fqn
                for k, v in params.items():
                    assert node.get_parameter(k).value == v, (fqn, k)
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize('name', FILES)
def test_every_key_is_declared_by_its_node(name: str) -> None:
    sources = {
        '/sam/sam_sim': 'sam_sim/sam_sim/settings.py',
        '/sam/sam_winch_driver': 'sam_winch_driver/sam_winch_driver/node.py',
        '/sam/sam_admittance': 'sam_admittance/sam_admittance/node.py',
        '/sam/sam_wbc': 'sam_wbc/sam_wbc/wbc_params.py',
    }
    root = CONFIG.parent.parent
    for fqn, body in yaml.safe_load((CONFIG / name).read_text()).items():
        text = (root / sources[fqn]).read_text() + (root / 'sam_wbc/sam_wbc/config.py').read_text()
        for k in body['ros__parameters']:
            assert f"'{k}'" in text, f'{name}: {fqn} declares no parameter {k!r}'
