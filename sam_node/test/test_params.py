"""sam_node.params: declared with full descriptors, read back coerced, every refusal one error
naming the parameter, its value and the accepted range."""

from __future__ import annotations

import pytest
from rclpy.exceptions import ParameterException

from sam_node.params import ParameterError, ParamSpec, ParamTable, coerce, install_param_validation

SPECS = [
    ParamSpec('rate_hz', 100.0, 'float', 'publication rate', unit='Hz', range=(1.0, 1000.0)),
    ParamSpec('depth', 10, 'int', 'queue depth', range=(1, 100), read_only=True),
    ParamSpec('frame', 'hook', 'str', 'frame of the targets'),
    ParamSpec('direction', [1.0, 0.0, 0.0], 'vec3', 'direction in hook'),
    ParamSpec('cpus', None, 'int_array', 'CPUs (unset = all)', range=(0, 63)),
]


def _node(ros_context, **values):
    import rclpy
    from rclpy.parameter import Parameter

    return rclpy.create_node('params_probe', context=ros_context,
                             parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def test_declared_with_descriptions_units_ranges_and_read_only(ros_context) -> None:
    node = _node(ros_context)
    try:
        table = ParamTable(node, SPECS)
        rate, depth = node.describe_parameters(['rate_hz', 'depth'])
        assert rate.description == 'publication rate [Hz]' and not rate.read_only
        assert (rate.floating_point_range[0].from_value, rate.floating_point_range[0].to_value) == (1.0, 1000.0)
        assert depth.read_only and depth.integer_range[0].to_value == 100
        assert table.values() == {'rate_hz': 100.0, 'depth': 10, 'frame': 'hook', 'direction': (1.0, 0.0, 0.0),
                                  'cpus': None}
    finally:
        node.destroy_node()


def test_an_integer_literal_for_a_float_is_taken(ros_context) -> None:
    node = _node(ros_context, rate_hz=500, cpus=[1, 2])
    try:
        v = ParamTable(node, SPECS).values()
        assert v['rate_hz'] == 500.0 and isinstance(v['rate_hz'], float) and v['cpus'] == [1, 2]
    finally:
        node.destroy_node()


@pytest.mark.parametrize(('name', 'value', 'valid'), [
    ('rate_hz', 5000.0, '[1, 1000] Hz'), ('rate_hz', 5000, '[1, 1000] Hz'), ('depth', 0, '[1, 100]'),
    ('frame', 3, 'a string'), ('cpus', [64], '[0, 63]'),
])
def test_a_refusal_names_the_parameter_its_value_and_the_range(ros_context, name, value, valid) -> None:
    node = _node(ros_context, **{name: value})
    try:
        with pytest.raises(ParameterError) as e:
            ParamTable(node, SPECS).values()
        assert e.value.name == name and valid in str(e.value) and repr(e.value.value) in str(e.value)
        assert isinstance(e.value, ParameterException) and isinstance(e.value, ValueError)
    finally:
        node.destroy_node()


def test_set_parameters_are_validated_by_the_build_function(ros_context) -> None:
    from rclpy.parameter import Parameter

    node = _node(ros_context)
    applied = []
    try:
        table = ParamTable(node, SPECS)
        install_param_validation(node, table, lambda v: v['rate_hz'], lambda r, changed: applied.append((r, changed)))
        assert not node.set_parameters([Parameter('rate_hz', value=0.5)])[0].successful
        assert node.set_parameters([Parameter('rate_hz', value=200)])[0].successful
        assert applied == [(200.0, {'rate_hz'})]
        assert not node.set_parameters([Parameter('depth', value=20)])[0].successful  # read-only
    finally:
        node.destroy_node()


def test_coerce_without_ros() -> None:
    spec = ParamSpec('gain', 1.0, 'float', 'gain', range=(0.0, 2.0))
    assert coerce(spec, 2) == 2.0
    with pytest.raises(ParameterError, match=r"'gain' = True .*finite number"):
        coerce(spec, True)
