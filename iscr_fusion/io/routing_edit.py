"""Setting the string routings of a robot description document (the output of ``iscr-fusion design``).

Used with :func:`iscr_fusion.io.descriptions.write_edited`: only the routing keys of the strings
change; every other key, comment and the order of the file stay as written.  A string that is kept
is edited in place (its ``name``, ``sigma`` and any other key untouched; a routing key that no
longer applies, e.g. ``turns`` of a string that became ``parallel``, is removed; a new key goes
where the description's convention puts it).  New strings are appended in the style of the
segment's others (flow ``{...}`` mappings if they are); dropped strings are removed from the end.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ruamel.yaml.comments import CommentedMap, CommentedSeq

from .descriptions import element, flow_list, number

ROUTING_KEYS = ("routing", "radius", "phase_deg", "turns", "end", "table")
"""The keys of a string that a design sets (a value of None removes the key)."""
KEY_ORDER = ("name", "routing", "radius", "phase_deg", "turns", "end", "table", "sigma")
"""Where a new key goes among a string's keys (datasets/README.md section 2)."""


def _value(key: str, v: Any) -> Any:
    if key == "routing":
        return str(v)
    if key == "table":
        t = CommentedMap((k, flow_list(list(v[k]))) for k in ("s", "rx", "ry"))
        t.fa.set_flow_style()
        return t
    return number(v)


def _put(m: CommentedMap, key: str, value: Any) -> None:
    if key in m:
        m[key] = value
        return
    before = set(KEY_ORDER[: KEY_ORDER.index(key)])
    keys = list(m.keys())
    pos = max((i + 1 for i, k in enumerate(keys) if k in before), default=0)
    m.insert(pos, key, value)


def set_strings(doc: CommentedMap, segment: str, strings: Sequence[dict[str, Any]]) -> None:
    """Give ``segment`` exactly ``strings``: mappings with ``name``, ``sigma`` and the
    :data:`ROUTING_KEYS` (None: remove the key).  Strings already there (matched by name, in order)
    keep their other keys and their ``sigma``; the others are appended.

    Raises ``KeyError`` for an unknown segment and ``ValueError`` when a kept string is not at its
    place (the design keeps the first strings in description order).
    """
    seg = element(doc, segment)
    seq = seg.get("strings")
    if not isinstance(seq, CommentedSeq):
        seq = CommentedSeq()
        keys = list(seg.keys())
        seg.insert(keys.index("tendons") if "tendons" in keys else len(keys), "strings", seq)
    flow = all(isinstance(p, CommentedMap) and p.fa.flow_style() for p in seq) if len(seq) else True
    for i, s in enumerate(strings):
        if i < len(seq):
            m = seq[i]
            if not isinstance(m, CommentedMap) or m.get("name") != s["name"]:
                raise ValueError(f"{segment}: string {i} is {m.get('name') if isinstance(m, dict) else m!r}, "
                                 f"expected {s['name']!r}")
        else:
            m = CommentedMap()
            if flow:
                m.fa.set_flow_style()
            m["name"] = s["name"]
            m["sigma"] = number(s["sigma"])
            seq.append(m)
        for key in ROUTING_KEYS:
            v = s.get(key)
            if v is None:
                m.pop(key, None)
            else:
                _put(m, key, _value(key, v))
    while len(seq) > len(strings):
        del seq[len(seq) - 1]
