"""YAML files (cameras, configs) whose errors say file, line and key.

Syntax errors carry PyYAML's mark (line, column). A file that parses but holds a bad value is
checked by its consumer, whose ``ValueError`` names the key (``sensor: unknown field(s)
['substep']``, ``effects.flicker: ...``, ``train.epochs ...``); :func:`locate` finds that key in
the file and prefixes the message with ``FILE:LINE: key K:``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Callable

import yaml


def _where(path: Path, line: int, key: str | None) -> str:
    return f"{path}:{line}" + (f": key {key!r}" if key else "")


def _key_on_line(text: str, line: int) -> str | None:
    """The mapping key written on 0-based ``line`` of ``text`` (``  sigma: [0.1`` -> ``sigma``)."""
    lines = text.splitlines()
    m = re.match(r"\s*(?:-\s*)?([\w.-]+)\s*:", lines[line]) if 0 <= line < len(lines) else None
    return m.group(1) if m else None


def read_yaml(path: str | os.PathLike, what: str) -> Any:
    """Parse a YAML file; ``ValueError`` ``"{what}: FILE:LINE:COL: problem"`` on a syntax error.

    Raises:
        ValueError: unreadable file or invalid YAML (naming ``what``, the file, line and column).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ValueError(f"{what}: cannot read {str(p)!r}: {e.strerror or e}") from None
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"{p}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(p)
        start = e.context_mark if e.context_mark is not None and mark is not None and \
            e.context_mark.line != mark.line else None
        key = _key_on_line(text, (start or mark).line) if (start or mark) is not None else None
        if start is not None:
            where += f" (opened at line {start.line + 1})"
        if key:
            where += f": key {key!r}"
        problem = " ".join(x for x in (e.context, e.problem) if x)
        raise ValueError(f"{what}: {where}: invalid YAML: {problem}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{what}: {p}: invalid YAML: {e}") from None


def key_lines(text: str) -> tuple[dict[str, int], dict[str, int]]:
    """(dotted key path -> line, scalar value -> line) of a YAML document, 1-based, first occurrence.

    List items keep their parent's path (``effects.sigma`` for ``effects: [{sigma: 0.1}]``).
    """
    keys: dict[str, int] = {}
    values: dict[str, int] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                path = f"{prefix}.{k.value}" if prefix else str(k.value)
                keys.setdefault(path, k.start_mark.line + 1)
                walk(v, path)
        elif isinstance(node, yaml.SequenceNode):
            for item in node.value:
                walk(item, prefix)
        elif isinstance(node, yaml.ScalarNode):
            values.setdefault(str(node.value), node.start_mark.line + 1)

    try:
        walk(yaml.compose(text), "")
    except yaml.YAMLError:
        pass
    return keys, values


def locate(path: str | os.PathLike, message: str) -> str | None:
    """``FILE:LINE: key K`` for the key (or value) of ``path`` that ``message`` names, else None.

    Preference: the longest dotted key path written in the message, then a quoted key or value
    (``['substep']``, ``'blurr'``), then the message's leading ``name:``.
    """
    p = Path(path)
    try:
        keys, values = key_lines(p.read_text())
    except OSError:
        return None
    for k in sorted(keys, key=len, reverse=True):
        if "." in k and re.search(rf"(?<![\w.]){re.escape(k)}(?![\w])", message):
            return _where(p, keys[k], k)
    for q in re.findall(r"'([^']+)'", message):
        for k in sorted(keys, key=len, reverse=True):
            if k == q or k.endswith("." + q):
                return _where(p, keys[k], k)
        if q in values:
            return _where(p, values[q], None) + f": value {q!r}"
    lead = re.match(r"([\w.]+):", message)
    if lead:
        name = lead.group(1)
        for k in sorted(keys, key=len):
            if k == name or k.endswith("." + name):
                return _where(p, keys[k], k)
    return None


def with_location(path: str | os.PathLike, what: str, build: Callable[[], Any]) -> Any:
    """``build()``, with a ``ValueError`` re-raised as ``"{what}: FILE:LINE: key K: message"``."""
    try:
        return build()
    except ValueError as e:
        msg = str(e)
        where = locate(path, msg) or str(path)
        raise ValueError(f"{what}: {where}: {msg}") from None
