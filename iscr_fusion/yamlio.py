"""The one YAML dialect of every file the tool reads (``datasets/README.md`` section 2).

Robot descriptions, scenarios, the description ``design`` and ``tune`` edit, ``ros -p
robot:=...`` and bag metadata are all read by :func:`load_text` (their text read with
:func:`iscr_fusion.safeio.read_text`): PyYAML's
safe loader (YAML 1.1: ``yes``/``no`` are booleans, ``0o17`` is a string) with four rules of its own:

* a **duplicate key** in one mapping is refused, naming the key and both lines (PyYAML alone keeps
  the last one); keys merged in with ``<<: *anchor`` may be overridden as usual;
* **aliases are bounded**: at most :data:`MAX_ALIASES` alias uses, and the document expanded
  (every alias replaced by a copy of what it names) at most :data:`MAX_NODES` nodes, so that no
  few kilobytes of nested aliases can cost gigabytes in code that walks the values;
* **floats in exponent form without a dot** (``1e-4``, as YAML 1.2 and JSON write them) are
  floats, not the strings YAML 1.1 makes of them;
* every error is **one bounded line** with the line and column of the fault (a tab, which
  YAML never allows for indentation, says so).

:func:`show` is the bounded ``repr`` of a value for an error message: it stops building once
:data:`SHOWN` characters are written, so a value of a million nested aliases costs no more than
a short one.  This module sits beside :mod:`iscr_fusion.safeio` and imports no other part of the
package, so that every layer may use it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, SequenceNode

__all__ = ["MAX_ALIASES", "MAX_NODES", "SHOWN", "cut", "load_text", "show"]

MAX_ALIASES = 1000
"""Alias uses (``*name``) in one document."""
MAX_NODES = 1_000_000
"""Nodes of one document with every alias expanded (a 4 MiB text without aliases holds fewer)."""
SHOWN = 60
"""Characters of a value shown in an error message (:func:`show`)."""
PART = 160
"""Characters of each part (problem, context, key) of a YAML error message."""

_FLOAT_12 = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
"""Exponent floats without a dot (``1e-4``, ``2E+3``), which YAML 1.1 reads as strings."""
_MERGE = "tag:yaml.org,2002:merge"


def cut(text: str, limit: int = PART) -> str:
    """``text`` cut to at most ``limit`` characters (``...`` marks a cut)."""
    return text if len(text) <= limit else text[:max(limit - 3, 0)] + "..."


def show(v: Any, limit: int = SHOWN) -> str:
    """A ``repr`` of a YAML value (scalars, lists, mappings, shared by aliases or not) of at most
    ``limit`` characters, built piece by piece and stopped once ``limit`` is passed: the cost is
    bounded by ``limit``, never by the size of the value."""
    out: list[str] = []
    size = 0
    # a stack of pending pieces: a value to show, or a literal string
    stack: list[tuple[bool, Any]] = [(False, v)]
    while stack and size <= limit:
        literal, item = stack.pop()
        if literal:
            piece = item
        elif isinstance(item, str):
            piece = repr(item[:limit + 1])
        elif isinstance(item, (list, tuple)):
            opening, closing = ("[", "]") if isinstance(item, list) else ("(", ")")
            pending: list[tuple[bool, Any]] = []
            for i, x in enumerate(item[:limit]):
                if i:
                    pending.append((True, ", "))
                pending.append((False, x))
            if len(item) > limit:
                pending.append((True, ", ..."))
            pending.append((True, "," + closing if isinstance(item, tuple) and len(item) == 1 else closing))
            stack.extend(reversed(pending))
            piece = opening
        elif isinstance(item, dict):
            pending = []
            for i, (k, x) in enumerate(item.items()):
                if i >= limit:
                    pending.append((True, ", ..."))
                    break
                if i:
                    pending.append((True, ", "))
                pending += [(False, k), (True, ": "), (False, x)]
            pending.append((True, "}"))
            stack.extend(reversed(pending))
            piece = "{"
        elif isinstance(item, int) and not isinstance(item, bool) and item.bit_length() > 4 * limit:
            piece = f"<an integer of {item.bit_length()} bits>"
        else:
            piece = repr(item)[:limit + 1]
        out.append(piece)
        size += len(piece)
    return cut("".join(out) + ("..." if stack else ""), limit)


class _Refused(Exception):
    """A rule of this dialect broken at ``mark``."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem)
        self.problem = problem
        self.mark = mark


class _Loader(yaml.SafeLoader):
    """PyYAML's pure-Python safe loader with the rules of the module docstring."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.aliases = 0

    def compose_node(self, parent: Node | None, index: Any) -> Node | None:
        if self.check_event(AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                raise _Refused(f"more than {MAX_ALIASES} aliases", self.peek_event().start_mark)  # type: ignore[no-untyped-call]  # PyYAML's
        node: Node | None = super().compose_node(parent, index)
        return node

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    raise _Refused(f"a key must be a scalar, got {show(key)}", key_node.start_mark) from None
                if first is not None:
                    raise _Refused(f"duplicate key {show(key)} (first at line {first.line + 1}); "
                                   "give each key once", key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789"))


def _check_expansion(root: Node) -> None:
    """Refuse a node graph whose expansion (aliases copied out) exceeds :data:`MAX_NODES` nodes;
    iterative, each distinct node visited once."""
    size: dict[int, int] = {}
    stack: list[tuple[Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        if id(node) in size:
            continue
        if isinstance(node, SequenceNode):
            children: list[Node] = list(node.value)
        elif isinstance(node, MappingNode):
            children = [x for pair in node.value for x in pair]
        else:
            size[id(node)] = 1
            continue
        if not done:
            stack.append((node, True))
            stack.extend((c, False) for c in children if id(c) not in size)
            continue
        total = 1 + sum(size[id(c)] for c in children)
        if total > MAX_NODES:
            raise _Refused(f"aliases expand this value to more than {MAX_NODES} nodes", node.start_mark)
        size[id(node)] = total


def _where(mark: Any) -> str:
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


def _message(exc: yaml.YAMLError) -> str:
    """PyYAML's error as one bounded line: where, the problem, and what it was doing."""
    if not isinstance(exc, yaml.MarkedYAMLError):
        return cut(" ".join(str(exc).split()) or "syntax error")
    problem = cut(" ".join((exc.problem or exc.context or "syntax error").split()))
    context = f" ({cut(' '.join(exc.context.split()))})" if exc.context and exc.problem else ""
    hint = "; indent with spaces, YAML does not allow tabs there" if "'\\t'" in problem else ""
    return f"{_where(exc.problem_mark or exc.context_mark)}: {problem}{context}{hint}"


def load_text(text: str, source: str | Path, error: type[Exception]) -> Any:
    """The value of one YAML document ``text`` in this module's dialect.

    Parameters
    ----------
    text : the document.
    source : names it in the messages (a path).
    error : the :class:`~iscr_fusion.errors.IscrFusionError` subclass raised for a document that
        is not valid YAML or breaks a rule of the dialect: ``"{source}: not valid YAML at line L,
        column C: {problem}"``, at most a few hundred characters.
    """
    where = cut(str(source), 4 * PART)
    loader: _Loader | None = None
    try:
        loader = _Loader(text)
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expansion(node)
        return loader.construct_document(node)
    except _Refused as exc:
        raise error(f"{where}: not valid YAML{_where(exc.mark)}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        msg = _message(exc)
        raise error(f"{where}: not valid YAML{msg if msg.startswith((' at', ':')) else ': ' + msg}") from None
    except RecursionError:
        raise error(f"{where}: not usable YAML (nested too deeply)") from None
    finally:
        if loader is not None:
            loader.dispose()
