"""The configuration as commented YAML (``wvn config``), documented from :mod:`wvn.config` itself.

Each field of the config dataclasses is documented once, by the string literal that follows it in
``wvn/config.py`` (an attribute docstring). :func:`field_docs` reads those strings from the
module's source with :mod:`ast`; :func:`commented_yaml` writes every key with its meaning (and
unit) as a comment above it, each section headed by its class docstring's first line, and
``(4, 4)`` matrices (``T_*`` fields of 16 numbers) as four rows of a flow list. The text loads
back, with :func:`wvn.config.load_config_dict`, to the configuration it was written from.

Example:
    >>> from wvn.config import WVNConfig, load_config_dict
    >>> import yaml
    >>> cfg = WVNConfig()
    >>> load_config_dict(yaml.safe_load(commented_yaml(cfg))) == cfg
    True
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import itertools
import re
import textwrap
from typing import Any

import yaml

from wvn import config as config_module
from wvn.config import WVNConfig

__all__ = ["class_docs", "commented_yaml", "field_docs"]

_WIDTH = 99
"""Longest comment line written (the repository's line length)."""


@functools.cache
def _parsed() -> ast.Module:
    return ast.parse(inspect.getsource(config_module))


@functools.cache
def field_docs() -> dict[str, dict[str, str]]:
    """Class name -> field name -> the field's docstring (dedented), for every config class."""
    out: dict[str, dict[str, str]] = {}
    for node in _parsed().body:
        if not isinstance(node, ast.ClassDef):
            continue
        docs: dict[str, str] = {}
        body = node.body
        for stmt, nxt in itertools.pairwise(body):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
        out[node.name] = docs
    return out


@functools.cache
def class_docs() -> dict[str, str]:
    """Class name -> first paragraph of its docstring, for every class of :mod:`wvn.config`."""
    out: dict[str, str] = {}
    for node in _parsed().body:
        if isinstance(node, ast.ClassDef):
            doc = ast.get_docstring(node) or ""
            out[node.name] = " ".join(doc.split("\n\n")[0].split())
    return out


def _plain_text(doc: str) -> str:
    """One paragraph of plain text: RST double backticks become single ones, lines joined."""
    return " ".join(re.sub(r"``([^`]*)``", r"`\1`", doc).split())


def _comment(text: str, indent: str) -> list[str]:
    width = max(40, _WIDTH - len(indent) - 2)
    return [
        f"{indent}# {line}"
        for line in textwrap.wrap(_plain_text(text), width, break_on_hyphens=False)
    ]


def _scalar(value: Any) -> str:
    """``value`` as one line of YAML (lists in flow style)."""
    if isinstance(value, tuple):
        value = list(value)
    text = yaml.safe_dump(value, default_flow_style=True, width=10**9, sort_keys=False).strip()
    return text.removesuffix("...").strip()


def _is_matrix(name: str, value: Any) -> bool:
    return name.startswith("T_") and isinstance(value, tuple | list) and len(value) == 16


def _matrix(name: str, value: Any, indent: str) -> list[str]:
    """A row-major ``(4, 4)`` matrix as a flow list of 16 numbers written in four rows."""
    rows = [", ".join(_scalar(float(v)) for v in value[r * 4 : r * 4 + 4]) for r in range(4)]
    pad = " " * (len(indent) + len(name) + 3)
    lines = [f"{indent}{name}: [{rows[0]},"]
    lines += [f"{pad}{row}," for row in rows[1:3]]
    lines.append(f"{pad}{rows[3]}]")
    return lines


def _section(obj: Any, indent: str) -> list[str]:
    docs = field_docs().get(type(obj).__name__, {})
    lines: list[str] = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            lines.append("")
            lines += _comment(class_docs().get(type(value).__name__, ""), indent)
            lines.append(f"{indent}{f.name}:")
            lines += _section(value, indent + "  ")
            continue
        lines += _comment(docs.get(f.name, ""), indent)
        if _is_matrix(f.name, value):
            lines += _matrix(f.name, value, indent)
        else:
            lines.append(f"{indent}{f.name}: {_scalar(value)}")
    return lines


def commented_yaml(cfg: WVNConfig) -> str:
    """``cfg`` as YAML with each key's documentation as a comment above it (see the module)."""
    head = [
        "# wvn configuration: every key with its meaning and unit (from src/wvn/config.py).",
        "# Use it with `--config FILE`; check a file with `wvn config --check FILE`.",
    ]
    return "\n".join(head + _section(cfg, "")) + "\n"
