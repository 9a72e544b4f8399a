"""Duplicate keys are refused in every project file, naming the key and its lines."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from psr_ros.core.limit_cycle.table import load_table
from psr_ros.core.rig.config import load_rig_config
from psr_ros.core.yaml_strict import DuplicateKeyError, load_yaml
from psr_ros.errors import PsrError
from psr_ros.graph import load_graph

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def test_a_repeated_key_names_both_lines() -> None:
    with pytest.raises(DuplicateKeyError, match=r"duplicate key 'max' at line 3 \(first at "
                                                r"line 2\)"):
        load_yaml('servo:\n  max: 0.17\n  max: 1.5\n')
    assert load_yaml('a: {b: 1}\nc: [1, 1]\n') == {'a': {'b': 1}, 'c': [1, 1]}


def _with_second_line(path: Path, after: str, extra: str, tmp_path: Path) -> Path:
    text = path.read_text()
    assert after in text
    out = tmp_path / path.name
    out.write_text(text.replace(after, after + extra, 1))
    return out


def test_rig_config_refuses_a_second_servo_travel(tmp_path: Path) -> None:
    rig = _with_second_line(CONFIG / 'rigs' / 'hawk_1dof.yaml', '  servo:\n',
                            '    max: 1.5\n', tmp_path)
    with pytest.raises(PsrError, match="duplicate key 'max'"):
        load_rig_config(rig)
    assert yaml.safe_load(rig.read_text())['rig']['servo']['max'] < 1.0, \
        'the plain loader would have taken the second value silently'


def test_tables_and_graphs_refuse_duplicates(tmp_path: Path) -> None:
    table = tmp_path / 'table.yaml'
    table.write_text((CONFIG / 'models' / 'hawk_table1.yaml').read_text()
                     + '\nlimit_cycle_model: {}\n')
    with pytest.raises(PsrError, match="duplicate key 'limit_cycle_model'"):
        load_table(table)
    graph = tmp_path / 'graph.yaml'
    graph.write_text((CONFIG / 'graphs' / 'rig_hawk.yaml').read_text() + '\ngraph: {}\n')
    with pytest.raises(PsrError, match="duplicate key 'graph'"):
        load_graph(graph, {})
