"""sam.yaml: every constant has a unit and a source; bad files fail naming the offending key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from sam_description import ConfigError, load_config
from sam_description.config import default_config_path


def _leaves(node, prefix=''):
    if isinstance(node, dict) and 'value' in node:
        yield prefix, node
    elif isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, f'{prefix}.{k}' if prefix else k)


def test_every_constant_has_value_unit_and_source() -> None:
    data = yaml.safe_load(default_config_path().read_text())
    leaves = dict(_leaves({k: v for k, v in data.items() if k != 'format_version'}))
    assert len(leaves) > 50
    for key, leaf in leaves.items():
        assert set(leaf) == {'value', 'unit', 'source'}, key
        assert str(leaf['source']).strip(), key
    # every leaf is consumed by the loader (nothing in the file is silently ignored)
    assert set(load_config().sources) == set(leaves)


def test_paper_values() -> None:
    cfg = load_config()
    assert (cfg.cable.length_min, cfg.cable.length_max) == (0.5, 1.3)
    assert cfg.winch.gear_ratio == 343 / 8
    assert cfg.winch.encoder_counts_per_turn == 500 and cfg.winch.increments_per_turn == 2000
    assert cfg.can.bitrate == 1_000_000
    assert cfg.admittance.mass.tolist() == [0.8] * 3 and cfg.admittance.damping.tolist() == [1.6] * 3
    assert cfg.arm.torque_limit.tolist() == [176, 176, 100, 100, 100, 38, 38]
    assert cfg.arm.velocity_limit[0] == pytest.approx(math.radians(110))
    assert cfg.winch.motor_max_speed == pytest.approx(6000 * 2 * math.pi / 60)


def test_attachment_points_from_radius_and_angles() -> None:
    cfg = load_config()
    a = cfg.platform.attachments
    assert a.shape == (3, 3)
    assert a[0, 0] == pytest.approx(0.0, abs=1e-15) and a[0, 1] == pytest.approx(0.30)
    assert (a[:, 2] == 0.125).all()


def _write(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load(default_config_path().read_text())
    mutate(data)
    p = tmp_path / 'sam.yaml'
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize('mutate,match', [
    (lambda d: d['cable'].pop('length_max'), "missing constant 'cable.length_max'"),
    (lambda d: d['cable']['length_min'].update(value=2.0), 'length_min 2.0 must be < cable.length_max'),
    (lambda d: d['winch']['spool_radius'].update(value=-0.01), "'winch.spool_radius' = -0.01 must be a finite positive"),
    (lambda d: d['winch']['gear_ratio'].update(value=float('nan')), "'winch.gear_ratio' = nan"),
    (lambda d: d['can']['node_ids'].update(value=[1, 1, 2]), 'three distinct ids'),
    (lambda d: d['arm']['link_masses'].update(value=[1.0] * 6), "'arm.link_masses' must be a finite array of shape"),
    (lambda d: d['platform']['mass'].update(source=''), 'empty source'),
    (lambda d: d['platform'].update(mass=25.0), r"must be \{value, unit, source\}"),
    (lambda d: d['winch']['direction'].update(value=[1, 0, 1]), 'direction must be'),
])
def test_bad_config_is_rejected_naming_the_key(tmp_path: Path, mutate, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config(_write(tmp_path, mutate))


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='cannot read'):
        load_config(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('cable: [unclosed')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_config(bad)


def test_env_override(tmp_path: Path, monkeypatch) -> None:
    p = _write(tmp_path, lambda d: d['platform']['mass'].update(value=30.0))
    monkeypatch.setenv('SAM_CONFIG', str(p))
    assert load_config().platform.mass == 30.0
