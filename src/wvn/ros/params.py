"""Every configuration key as a ROS parameter of the node (docs/ROS2.md, "Parameters").

A key ``section.field`` of :class:`wvn.config.WVNConfig` is the parameter ``section.field``.
Values come, lowest precedence first, from the defaults, the YAML file named by the ``config``
parameter, then the node's parameter overrides (``-p key:=value``, ``--params-file`` whose
``ros__parameters`` hold the same nested sections as the YAML, or ``parameter_overrides``).
An override naming no key stops the node with :class:`~wvn.errors.ConfigError` naming it.
Parameters are read-only once declared: the configuration is read at start.
"""

from __future__ import annotations

import array
import dataclasses
import typing
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from wvn.config import WVNConfig, config_to_dict, load_config_dict, read_config_file
from wvn.config_doc import field_docs
from wvn.errors import ConfigError

__all__ = ["NODE_PARAMETERS", "declare_config", "flatten"]

NODE_PARAMETERS = ("config", "checkpoint_path", "learn")
"""Parameters of the node that are not configuration keys."""

_ROS_OWN = ("use_sim_time", "start_type_description_service")
"""Parameters every rclpy node declares itself."""


def flatten(nested: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``: dotted keys of every leaf (lists are leaves)."""
    out: dict[str, Any] = {}
    for key, value in nested.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in flat.items():
        *sections, leaf = name.split(".")
        node = out
        for s in sections:
            node = node.setdefault(s, {})
        node[leaf] = value
    return out


def _descriptions() -> dict[str, str]:
    """Dotted key -> the field's docstring, first line."""
    hints = typing.get_type_hints(WVNConfig)
    docs = field_docs()
    out: dict[str, str] = {}
    for section in dataclasses.fields(WVNConfig):
        cls = hints[section.name]
        for name, doc in docs.get(cls.__name__, {}).items():
            out[f"{section.name}.{name}"] = " ".join(doc.split())
    return out


def _from_ros(value: Any) -> Any:
    """A parameter value as the YAML loader would give it (arrays as lists)."""
    if isinstance(value, array.array | list | tuple):
        return list(value)
    return value


def _unknown_overrides(node: Node, keys: dict[str, Any]) -> list[str]:
    """Overrides given to ``node`` that name no key (rclpy keeps them in ``_parameter_overrides``:
    every ``-p``, ``--params-file`` entry for this node and ``parameter_overrides`` argument)."""
    overrides: dict[str, Any] = getattr(node, "_parameter_overrides", {})
    known = set(keys) | set(NODE_PARAMETERS) | set(_ROS_OWN)
    return sorted(n for n in overrides if n not in known and not n.startswith("qos_overrides."))


def declare_config(node: Node, config_path: str) -> WVNConfig:
    """Declare every configuration key on ``node`` and return the configuration they give.

    Args:
        node: the node, whose parameter overrides take precedence over the file.
        config_path: YAML configuration file (empty: the defaults).

    Raises:
        ConfigError: the file is unreadable, a key in it or an override is unknown (named), or a
            value is invalid (its key named).
    """
    base = read_config_file(config_path) if config_path else {}
    defaults = flatten(config_to_dict(load_config_dict(base)))
    unknown = _unknown_overrides(node, defaults)
    if unknown:
        raise ConfigError(f"unknown parameter(s): {', '.join(unknown)}")
    docs = _descriptions()
    values: dict[str, Any] = {}
    for name, default in defaults.items():
        descriptor = ParameterDescriptor(
            description=docs.get(name, ""), read_only=True, dynamic_typing=True
        )
        values[name] = _from_ros(node.declare_parameter(name, default, descriptor).value)
    return load_config_dict(_unflatten(values))
