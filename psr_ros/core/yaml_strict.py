"""YAML loading that refuses duplicate keys.

PyYAML's safe loader lets a repeated key silently win (a second ``max:`` under ``servo:``
would widen the servo travel); every project file (rig configs, model tables, graphs) is read
through :func:`load_yaml`, which names the key and both lines instead.
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode


class DuplicateKeyError(ConstructorError):
    """A mapping repeats a key; the message names it and the lines of both."""


class _StrictLoader(yaml.SafeLoader):
    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                first = seen.get(key)
            except TypeError:   # an unhashable key: the base class reports it
                continue
            if first is not None:
                raise DuplicateKeyError(
                    f'while reading the mapping at line {node.start_mark.line + 1}', None,
                    f'duplicate key {key!r} at line {line} (first at line {first}); keep one',
                    key_node.start_mark)
            seen[key] = line
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str) -> Any:
    """Parse YAML like ``yaml.safe_load``, but raise DuplicateKeyError on a repeated key.

    Raises:
        yaml.YAMLError: Invalid YAML, a duplicate key included.
    """
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
