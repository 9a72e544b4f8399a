"""Node graphs: the YAML description of which processes make up a running rig.

A graph file (config/graphs/*.yaml) lists nodes, each started as its own process:

```yaml
graph:
  name: hawk_rig
  namespace: psr                 # ROS namespace of every node unless a node says otherwise
  shutdown_timeout: 5.0          # s between SIGINT and SIGTERM when the graph stops
  env: {RCUTILS_COLORIZED_OUTPUT: "0"}
  variables: {time_scale: "1"}   # defaults of ${...} variables; --var overrides them
  nodes:
    - name: rig_emulator
      executable: rig_emulator   # found as `ros2 run` finds it: <prefix>/lib/<package>/<exe>
      ros_args: false            # a plain process: no --ros-args appended
      arguments: [${config}/rigs/hawk_1dof.yaml, --port, ${run}/rig]
    - name: daq_node
      executable: daq_node
      parameters: [${config}/params/daq_node.yaml]     # ROS parameter files
      overrides: {port: "${run}/rig"}                   # single parameters, typed as in YAML
      restart: on-failure        # never (default) | on-failure | always
      max_restarts: 3
      required: true             # its death (after any restarts) fails the whole graph
      exit_ends_graph: false     # true: its clean exit stops the graph with success
```

`${name}` is replaced by launcher variables: `config` (the package's config folder), `run`
(a folder for this run's sockets and generated files), `log` (the log folder), defaults from
the graph's own `variables:` mapping, and any given with `psr launch --var name=value`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from psr_ros.core.yaml_strict import load_yaml
from psr_ros.errors import InputError

RESTART_POLICIES = ('never', 'on-failure', 'always')
_VARIABLE = re.compile(r'\$\{([A-Za-z_][A-Za-z0-9_]*)\}')
_NODE_NAME = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')


@dataclass(frozen=True)
class NodeSpec:
    """One process of a graph.

    Attributes:
        name: Unique name; also the ROS node name (`__node:=`) when `ros_args` is true.
        executable: Executable name inside `<prefix>/lib/<package>/`.
        package: ament package that provides the executable.
        namespace: ROS namespace (without leading slash), '' for the root.
        arguments: Command-line arguments before any --ros-args.
        parameters: ROS parameter files.
        overrides: Single ROS parameters applied after the files.
        ros_args: Append `--ros-args` with name, namespace and parameters.
        restart: Restart policy, one of RESTART_POLICIES.
        max_restarts: Restarts allowed before the node counts as dead.
        required: A dead required node fails the graph.
        exit_ends_graph: A clean exit (code 0) of this node stops the graph with success.
        env: Extra environment variables for this process.
    """

    name: str
    executable: str
    package: str = 'psr_ros'
    namespace: str = ''
    arguments: tuple[str, ...] = ()
    parameters: tuple[str, ...] = ()
    overrides: dict[str, Any] = field(default_factory=dict)
    ros_args: bool = True
    restart: str = 'never'
    max_restarts: int = 3
    required: bool = True
    exit_ends_graph: bool = False
    env: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class GraphSpec:
    """A parsed graph file.

    Attributes:
        name: Graph name (used for the log folder).
        nodes: Processes in start order.
        shutdown_timeout: Seconds between SIGINT and SIGTERM on shutdown.
        env: Environment variables for every process.
        source: File the graph was read from, if any.
    """

    name: str
    nodes: tuple[NodeSpec, ...]
    shutdown_timeout: float = 5.0
    env: dict[str, str] = field(default_factory=dict)
    source: Path | None = None


def substitute(value: Any, variables: dict[str, str], where: str) -> Any:
    """Replace `${name}` in strings (recursively in lists and dicts)."""
    if isinstance(value, str):
        def lookup(match: re.Match[str]) -> str:
            key = match.group(1)
            if key not in variables:
                known = ', '.join(sorted(variables))
                raise InputError(
                    f'{where}: unknown variable ${{{key}}}; known: {known} '
                    f'(add more with --var {key}=VALUE)')
            return variables[key]
        return _VARIABLE.sub(lookup, value)
    if isinstance(value, list):
        return [substitute(item, variables, where) for item in value]
    if isinstance(value, dict):
        return {key: substitute(item, variables, where) for key, item in value.items()}
    return value


def _expect(condition: bool, where: str, message: str) -> None:
    if not condition:
        raise InputError(f'{where}: {message}')


def _string_list(value: Any, where: str) -> tuple[str, ...]:
    _expect(isinstance(value, list), where, 'expected a list')
    return tuple(str(item) for item in value)


def _parse_node(raw: Any, index: int, namespace: str, source: str) -> NodeSpec:
    where = f'{source}: graph.nodes[{index}]'
    _expect(isinstance(raw, dict), where, 'expected a mapping with at least name and executable')
    known = set(NodeSpec.__dataclass_fields__)
    unknown = sorted(set(raw) - known)
    _expect(not unknown, where, f'unknown key(s) {unknown}; known keys: {sorted(known)}')
    for key in ('name', 'executable'):
        _expect(isinstance(raw.get(key), str) and raw[key], f'{where}.{key}', 'missing (a string)')
    _expect(bool(_NODE_NAME.match(raw['name'])), f'{where}.name',
            f'{raw["name"]!r} is not a valid node name (letters, digits, underscores)')
    restart = raw.get('restart', 'never')
    _expect(restart in RESTART_POLICIES, f'{where}.restart',
            f'{restart!r} is not one of {", ".join(RESTART_POLICIES)}')
    max_restarts = raw.get('max_restarts', 3)
    _expect(isinstance(max_restarts, int) and max_restarts >= 0, f'{where}.max_restarts',
            'expected an integer >= 0')
    overrides = raw.get('overrides', {})
    _expect(isinstance(overrides, dict), f'{where}.overrides', 'expected a mapping name: value')
    env = raw.get('env', {})
    _expect(isinstance(env, dict), f'{where}.env', 'expected a mapping NAME: value')
    for key in ('ros_args', 'required', 'exit_ends_graph'):
        if key in raw:
            _expect(isinstance(raw[key], bool), f'{where}.{key}', 'expected true or false')
    return NodeSpec(
        name=raw['name'],
        executable=raw['executable'],
        package=str(raw.get('package', 'psr_ros')),
        namespace=str(raw.get('namespace', namespace)).strip('/'),
        arguments=_string_list(raw.get('arguments', []), f'{where}.arguments'),
        parameters=_string_list(raw.get('parameters', []), f'{where}.parameters'),
        overrides=dict(overrides),
        ros_args=raw.get('ros_args', True),
        restart=restart,
        max_restarts=max_restarts,
        required=raw.get('required', True),
        exit_ends_graph=raw.get('exit_ends_graph', False),
        env={str(key): str(value) for key, value in env.items()},
    )


def parse_graph(document: Any, variables: dict[str, str], source: str = '<graph>') -> GraphSpec:
    """Validate a loaded graph document and substitute its variables.

    Raises:
        InputError: naming the offending key and what it should be.
    """
    _expect(isinstance(document, dict) and isinstance(document.get('graph'), dict), source,
            'expected a top-level "graph:" mapping')
    defaults = document['graph'].get('variables', {})
    _expect(isinstance(defaults, dict), f'{source}: graph.variables',
            'expected a mapping name: default value')
    # Defaults may refer to the launcher's variables (e.g. '${log}/bag').
    variables = {**{str(k): substitute(str(v), variables, f'{source}: graph.variables.{k}')
                    for k, v in defaults.items() if str(k) not in variables}, **variables}
    graph = substitute(document['graph'], variables, source)
    nodes_raw = graph.get('nodes')
    _expect(isinstance(nodes_raw, list) and bool(nodes_raw), f'{source}: graph.nodes',
            'expected a non-empty list of nodes')
    namespace = str(graph.get('namespace', 'psr'))
    nodes = tuple(_parse_node(raw, i, namespace, source) for i, raw in enumerate(nodes_raw))
    names = [node.name for node in nodes]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    _expect(not duplicates, f'{source}: graph.nodes', f'duplicate node names {duplicates}')
    timeout = graph.get('shutdown_timeout', 5.0)
    _expect(isinstance(timeout, (int, float)) and timeout > 0, f'{source}: graph.shutdown_timeout',
            'expected seconds > 0')
    env = graph.get('env', {})
    _expect(isinstance(env, dict), f'{source}: graph.env', 'expected a mapping NAME: value')
    return GraphSpec(
        name=str(graph.get('name', Path(source).stem)),
        nodes=nodes,
        shutdown_timeout=float(timeout),
        env={str(key): str(value) for key, value in env.items()},
        source=Path(source) if source != '<graph>' else None,
    )


def graph_variables(path: str | os.PathLike[str]) -> dict[str, str]:
    """The `variables:` defaults a graph file declares, unsubstituted (for launch arguments)."""
    try:
        document = load_yaml(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise InputError(f'graph file {path}: {error}') from None
    graph = document.get('graph') if isinstance(document, dict) else None
    defaults = graph.get('variables', {}) if isinstance(graph, dict) else {}
    return {str(k): str(v) for k, v in defaults.items()} if isinstance(defaults, dict) else {}


def load_graph(path: str | os.PathLike[str], variables: dict[str, str]) -> GraphSpec:
    """Read and validate a graph file."""
    path = Path(path)
    try:
        document = load_yaml(path.read_text())
    except FileNotFoundError:
        raise InputError(f'graph file {path} does not exist') from None
    except yaml.YAMLError as error:
        raise InputError(f'graph file {path} is not valid YAML: {error}') from None
    return parse_graph(document, variables, str(path))
