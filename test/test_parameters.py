"""Node parameters: one source (the ParameterSpecs), full descriptors, generated docs."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rcl_interfaces.msg import IntegerRange
from rclpy.parameter import Parameter

from psr_ros.nodes.common import ParameterSpec
from psr_ros.nodes.parameter_docs import (
    NODES,
    PARAMETER_FILES,
    ParameterDocsError,
    parameter_file,
    render_readme,
    start_marker,
)
from psr_ros.nodes.sweep_node import SweepNode

REPO = Path(__file__).resolve().parent.parent
ALL_SPECS = [(node, spec) for node, cls in NODES.items() for spec in cls.PARAMETERS]


def spec_of(node: str, name: str) -> ParameterSpec:
    return next(s for s in NODES[node].PARAMETERS if s.name == name)


def test_integer_parameters_advertise_their_range() -> None:
    assert spec_of('daq_node', 'baudrate').descriptor().integer_range == [
        IntegerRange(from_value=1200, to_value=(1 << 63) - 1, step=1)]
    assert spec_of('recorder_node', 'checkpoint_messages').descriptor().integer_range[0] \
        .from_value == 1
    bounded = ParameterSpec('count', 5, 'how many', minimum=1, maximum=9)
    assert bounded.descriptor().integer_range == [IntegerRange(from_value=1, to_value=9, step=1)]
    assert not bounded.descriptor().floating_point_range
    for node, spec in ALL_SPECS:
        numeric = isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool)
        if numeric and (spec.minimum is not None or spec.maximum is not None):
            descriptor = spec.descriptor()
            assert descriptor.integer_range or descriptor.floating_point_range, \
                f'{node} {spec.name}: its range is not advertised'


@pytest.mark.parametrize('node, name, choices', [
    ('sweep_node', 'on_driver_restart', ('resume', 'abort')),
    ('recorder_node', 'storage', ('mcap', 'sqlite3')),
    ('estimator_node', 'mode', ('one_step', 'free_run'))])
def test_string_choices_are_advertised_and_enforced(node: str, name: str,
                                                     choices: tuple[str, ...]) -> None:
    spec = spec_of(node, name)
    assert spec.choices == choices
    listed = ', '.join(choices)
    descriptor = spec.descriptor()
    assert descriptor.additional_constraints == f'one of: {listed}'
    assert listed in descriptor.description
    assert spec.problem(choices[-1]) is None
    assert spec.problem('other') == f"{name} = 'other' is not one of: {listed}"


def test_a_refused_choice_at_runtime_names_the_choices(ros) -> None:
    node = ros.add(SweepNode(context=ros.context))
    result = node.set_parameters([Parameter('on_driver_restart', value='retry')])[0]
    assert not result.successful and 'resume, abort' in result.reason
    assert node.param('on_driver_restart') == 'resume'
    described = node.describe_parameter('on_driver_restart')
    assert described.additional_constraints == 'one of: resume, abort'


def test_read_only_parameters_say_so() -> None:
    for node, spec in ALL_SPECS:
        if spec.read_only:
            assert spec.descriptor().description.endswith('read-only: set at start-up'), \
                f'{node} {spec.name}'


@pytest.mark.parametrize('kwargs, message', [
    ({'default': 0, 'minimum': 1}, 'below the minimum'),
    ({'default': 2, 'minimum': 0.5}, 'not an integer'),
    ({'default': 1, 'choices': ('a',)}, 'string default'),
    ({'default': 'c', 'choices': ('a', 'b')}, 'not one of: a, b')])
def test_a_self_contradicting_spec_fails_where_it_is_written(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ParameterSpec('p', description='a parameter', **kwargs)


def test_readme_tables_are_generated_from_the_specs() -> None:
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    assert render_readme(readme) == readme, 'run tools/parameter_docs.py'
    for node, spec in ALL_SPECS:
        assert f'| `{spec.name}` |' in readme.split(start_marker(node))[1], (node, spec.name)


def test_readme_without_a_nodes_table_is_refused() -> None:
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    without = readme.replace(start_marker('fit_node'), '')
    with pytest.raises(ParameterDocsError, match='no markers for fit_node'):
        render_readme(without)


def test_parameter_files_are_generated_from_the_specs() -> None:
    files = sorted(p.stem for p in (REPO / 'config' / 'params').glob('*.yaml'))
    assert files == sorted(PARAMETER_FILES)
    for node in PARAMETER_FILES:
        path = REPO / 'config' / 'params' / f'{node}.yaml'
        assert path.read_text(encoding='utf-8') == parameter_file(node), \
            'run tools/parameter_docs.py'
        values = yaml.safe_load(path.read_text())['/**']['ros__parameters']
        specs = {s.name: s for s in NODES[node].PARAMETERS}
        for name, value in values.items():
            assert value == specs[name].default and type(value) is type(specs[name].default)

