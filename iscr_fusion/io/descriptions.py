"""Editing robot descriptions in place of a copy: change some values, keep everything else.

``tune`` and ``design`` write a new YAML that differs from its input only in the values they
set; every other key, every comment, the key order, flow style and indentation stay as written
(ruamel.yaml round trip).  ``tune`` hands over typed edits (:func:`write_edits`); ``design`` an
edit of the document (:func:`write_edited` with ``io.routing_edit``).  The result is validated as
a description before it is written, atomically (a temporary sibling renamed into place), and an
existing output is refused unless ``force``; the output may never be the input.

One dialect: the input is first read as every other command reads it
(:func:`iscr_fusion.yamlio.load_text`: duplicate keys refused, aliases bounded), and a document
that ruamel's YAML 1.2 reads differently from that (``yes``, ``0o17``, ``1:30``) is refused
naming the field; the output is validated as it will be read back.  Line endings are kept: a
file written with CRLF is edited and written with CRLF.
"""

from __future__ import annotations

import difflib
import io
import itertools
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.representer import RoundTripRepresenter

from ..errors import OutputError, RobotDescriptionError
from ..kinematics.description import validate_description
from ..safeio import read_text, write_text_atomic
from ..yamlio import cut, load_text, show

if TYPE_CHECKING:
    from ..estimation.tuning.result import DescriptionEdit

DIGITS = 6
"""Significant digits of the numbers an edit writes."""


INDENTS = [(m, s, o) for m, s, o in itertools.product((2, 4), (2, 4, 6), (0, 2, 4)) if o < s]
"""Candidate (mapping, sequence, offset) indentations; the one that writes the file back as it is wins."""


def _writer(mapping: int, sequence: int, offset: int) -> YAML:
    y = YAML(typ="rt")
    y.width = 4096
    y.preserve_quotes = True
    y.indent(mapping=mapping, sequence=sequence, offset=offset)
    return y


def _dump(y: YAML, doc: Any) -> str:
    buf = io.StringIO()
    y.dump(doc, buf)
    return buf.getvalue()


def _yaml(text: str) -> tuple[YAML, Any]:
    """Parse ``text`` and find the indentation that reproduces it (else the closest one)."""
    try:
        doc = _writer(2, 4, 2).load(text)
    except Exception as exc:  # ruamel raises several parser error classes
        raise RobotDescriptionError(f"not valid YAML ({str(exc).splitlines()[0]})") from None
    best: tuple[float, YAML] | None = None
    for m, s, o in INDENTS:
        y = _writer(m, s, o)
        out = _dump(y, doc)
        if out == text:
            return y, doc
        score = difflib.SequenceMatcher(None, out, text, autojunk=False).quick_ratio()
        if best is None or score > best[0]:
            best = (score, y)
    assert best is not None
    return best[1], doc


def newline_of(text: str) -> str:
    r"""The line ending of most of ``text``'s lines: ``"\r\n"`` or ``"\n"``."""
    crlf = text.count("\r\n")
    return "\r\n" if crlf and 2 * crlf >= text.count("\n") else "\n"


def _difference(a: Any, b: Any) -> tuple[str, Any, Any] | None:
    """The first field (a path) where two plain documents differ, with both values; None if equal
    (values are equal when of the same type and value; NaN equals NaN)."""
    stack: list[tuple[Any, Any, str]] = [(a, b, "")]
    while stack:
        a, b, where = stack.pop()
        if isinstance(a, dict) and isinstance(b, dict) and list(a) == list(b):
            stack.extend(reversed([(a[k], b[k], f"{where}.{cut(str(k), 60)}" if where else cut(str(k), 60))
                                   for k in a]))
        elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            stack.extend(reversed([(x, y, f"{where}[{i}]") for i, (x, y) in enumerate(zip(a, b))]))
        elif not (type(a) is type(b) and (a == b or (isinstance(a, float) and a != a and b != b))):
            return where or "the document", a, b
    return None


def load_round_trip(path: str | Path) -> tuple[YAML, CommentedMap]:
    """The description at ``path`` as an editable round-trip document (and the YAML that writes it back).

    The text must read the same in the tool's dialect (:func:`iscr_fusion.yamlio.load_text`) and
    in ruamel's round trip (``RobotDescriptionError`` naming the first field read differently).
    """
    path = Path(path)
    text = read_text(path, "robot description", RobotDescriptionError).replace("\r\n", "\n")
    ours = load_text(text, path, RobotDescriptionError)
    try:
        y, doc = _yaml(text)
    except RobotDescriptionError as exc:
        raise RobotDescriptionError(f"{path}: {exc}") from None
    if not isinstance(doc, CommentedMap) or not isinstance(ours, dict):
        raise RobotDescriptionError(f"{path}: a robot description must be a YAML mapping")
    differs = _difference(ours, plain(doc))
    if differs is not None:
        where, a, b = differs
        raise RobotDescriptionError(f"{path}: {where}: YAML 1.1 (every command) reads {show(a)}, YAML 1.2 "
                                    f"reads {show(b)}; write it so that both agree (quote a string, give a "
                                    "float a decimal point)")
    return y, doc


def number(v: float) -> float | int:
    """A float rounded to :data:`DIGITS` significant digits (an int stays an int)."""
    if isinstance(v, int) and not isinstance(v, bool):
        return v
    return float(f"{float(v):.{DIGITS}g}")


def flow_list(values: list[float]) -> CommentedSeq:
    """A YAML flow sequence ``[a, b, c]`` of rounded numbers."""
    seq = CommentedSeq([number(v) for v in values])
    seq.fa.set_flow_style()
    return seq


def elements(doc: CommentedMap) -> Iterator[CommentedMap]:
    """The chain elements of a description document."""
    yield from doc.get("chain", [])


def element(doc: CommentedMap, name: str) -> CommentedMap:
    """The chain element (joint or segment) called ``name``."""
    for e in elements(doc):
        if e.get("name") == name:
            return e
    raise KeyError(f"no chain element named {name!r}")


def sensor(doc: CommentedMap, name: str) -> CommentedMap:
    """The string or tendon entry called ``name``."""
    for e in elements(doc):
        for key in ("strings", "tendons"):
            for p in e.get(key, []) or []:
                if isinstance(p, CommentedMap) and p.get("name") == name:
                    return p
    raise KeyError(f"no string or tendon named {name!r}")


def plain(node: Any) -> Any:
    """A round-trip node as plain Python (dicts, lists, and scalars of the types ``bool``, ``int``,
    ``float``, ``str`` and ``None``, not ruamel's subclasses of them)."""
    if isinstance(node, dict):
        return {plain(k): plain(v) for k, v in node.items()}
    if isinstance(node, list):
        return [plain(v) for v in node]
    if type(node).__name__ == "ScalarBoolean":
        return bool(node)
    for kind in (bool, int, float, str):
        if isinstance(node, kind):
            return kind(node)
    return node


def write_edited(src: str | Path, dst: str | Path, edit: Callable[[CommentedMap], None], force: bool = False,
                 header: str | None = None) -> None:
    """Write ``dst``: the description ``src`` with ``edit(doc)`` applied, everything else unchanged.

    ``header`` (lines without ``#``) becomes a comment block at the top. Raises
    ``RobotDescriptionError`` when the edited description is invalid and ``OutputError`` when
    ``dst`` is ``src``, exists (without ``force``) or is not a regular file.
    """
    src, dst = Path(src), Path(dst)
    check_output(src, dst, force)
    newline = newline_of(read_text(src, "robot description", RobotDescriptionError))
    y, doc = load_round_trip(src)
    edit(doc)
    validate_description(plain(doc))
    text = _dump(y, doc)
    if header:
        text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines()) + text
    validate_description(load_text(text, dst, RobotDescriptionError))  # as every command will read it
    write_text_atomic(dst, text.replace("\n", newline) if newline != "\n" else text, OutputError)


def write_edits(src: str | Path, dst: str | Path, edits: Sequence[DescriptionEdit], force: bool = False,
                header: str | None = None) -> None:
    """Write ``dst``: the description ``src`` with ``edits`` set, every other line unchanged.

    Numbers are rounded to :data:`DIGITS` significant digits and vectors written as flow sequences
    (``[a, b, c]``); see :func:`write_edited` for ``force``, ``header`` and the errors raised.
    """
    from ..estimation.tuning.edits import apply_edits
    write_edited(src, dst, lambda doc: apply_edits(doc, edits, _node), force=force, header=header)


def _node(edit: DescriptionEdit) -> Any:
    """An edit's value as the document holds it: a string, a rounded number or a flow sequence."""
    v = edit.value
    if isinstance(v, str):
        return v
    if isinstance(v, tuple):
        return flow_list(list(v))
    return number(v)


def check_output(src: Path, dst: Path, force: bool) -> None:
    """Refuse an output that is the input, exists without ``force``, is not a regular file, or
    lies in a missing folder."""
    if dst.exists() and dst.resolve() == src.resolve():
        raise OutputError(f"{dst}: the output would replace the input description")
    if dst.exists() and not dst.is_file():
        raise OutputError(f"{dst}: exists and is not a regular file")
    if dst.exists() and not force:
        raise OutputError(f"{dst}: exists already (use --force to replace it)")
    if not dst.parent.is_dir():
        raise OutputError(f"{dst.parent}: no such directory")


class _Float(float):
    """A float written with a decimal point and a signed exponent (``1.0e-10``, never ``1e-10``,
    which YAML 1.1 readers such as PyYAML take for a string), to :data:`DIGITS` digits."""


def _represent_float(representer: Any, data: _Float) -> Any:
    text = f"{float(data):.{DIGITS}g}"
    mantissa, _, exponent = text.partition("e")
    if "." not in mantissa and mantissa.lstrip("-").isdigit():
        mantissa += ".0"
    return representer.represent_scalar("tag:yaml.org,2002:float", mantissa + ("e" + exponent if exponent else ""))


RoundTripRepresenter.add_representer(_Float, _represent_float)


def _flow_node(v: Any) -> Any:
    """A plain value as the document holds it: mappings as block maps, lists of numbers as flow
    sequences, lists of lists as block sequences of flow rows, numbers rounded."""
    if isinstance(v, dict):
        m = CommentedMap()
        for k, x in v.items():
            m[k] = _flow_node(x)
        return m
    if isinstance(v, list) and v and all(isinstance(x, list) for x in v):
        return CommentedSeq([_flow_node(x) for x in v])
    if isinstance(v, list):
        seq = CommentedSeq([_flow_node(x) for x in v])
        seq.fa.set_flow_style()
        return seq
    if isinstance(v, float):
        return _Float(v)
    return v


def write_prior(src: str | Path, dst: str | Path, section: dict[str, Any], force: bool = False,
                header: str | None = None) -> None:
    """Write ``dst``: the description ``src`` with its top-level ``prior:`` section set to ``section``
    (replacing any there was) and each segment's ``modes`` set to the prior's basis
    (``section["modes"]``), every other line unchanged (:func:`write_edited`)."""
    def edit(doc: CommentedMap) -> None:
        for name, modes in section["modes"].items():
            element(doc, name)["modes"] = flow_list(list(modes))
        doc.pop("prior", None)
        doc["prior"] = _flow_node(section)

    write_edited(src, dst, edit, force=force, header=header)
