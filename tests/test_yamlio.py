"""The one YAML dialect (``iscr_fusion/yamlio.py``): duplicate keys refused with their lines,
aliases bounded, messages bounded with line and column, values shown at a bounded cost."""
from __future__ import annotations

import time
import tracemalloc

import pytest

from iscr_fusion.errors import RobotDescriptionError, ScenarioError
from iscr_fusion.safeio import read_text
from iscr_fusion.yamlio import MAX_ALIASES, MAX_NODES, load_text, show


def load(text: str):
    return load_text(text, "r.yaml", RobotDescriptionError)


def refused(text: str) -> str:
    with pytest.raises(RobotDescriptionError) as e:
        load(text)
    return str(e.value)


def test_duplicate_keys_are_refused_with_the_key_and_both_lines():
    assert refused("a: 1\nb:\n  length: 0.25\n  length: 25.0\n") == (
        "r.yaml: not valid YAML at line 4, column 3: duplicate key 'length' (first at line 3); give each key once")
    assert "duplicate key 1" in refused("{1: a, 0x1: b}")  # the same key, written two ways
    assert "duplicate key 'name'" in refused("- {name: a}\n- {name: b, name: c}\n")


def test_merged_keys_may_be_overridden():
    assert load("base: &b {x: 1, y: 2}\nm:\n  <<: *b\n  x: 3\n")["m"] == {"x": 3, "y": 2}


def test_a_tab_says_so_with_its_line_and_column():
    msg = refused("chain:\n  - type: revolute\n\tname: j1\n")
    assert msg.startswith("r.yaml: not valid YAML at line 3, column 1: found character '\\t' that cannot start any "
                          "token (while scanning for the next token); indent with spaces"), msg


def test_syntax_errors_have_line_and_column_and_stay_short():
    assert refused("a: [1, 2\nb: 3\n").startswith("r.yaml: not valid YAML at line 2, column 2: ")
    long_anchor = "a: *" + "n" * 1_000_000 + "\n"
    assert len(refused(long_anchor)) < 300
    assert len(refused("a: '" + "y" * 1_000_000)) < 300
    assert "nested too deeply" in refused("[" * 20000 + "]" * 20000)
    assert "not valid YAML" in refused("a: \x00\n")  # a character YAML refuses
    assert "at line 2, column 1" in refused("a: 1\n---\nb: 2\n")  # one document


def _bomb(depth: int, width: int = 9) -> str:
    lines = [f"a0: &a0 [{', '.join(['1'] * width)}]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]" for i in range(1, depth + 1)]
    return "\n".join(lines) + f"\nencoder_sigma: *a{depth}\n"


def test_aliases_are_bounded_in_expansion_and_in_number():
    t0 = time.perf_counter()
    msg = refused(_bomb(9))
    assert msg == f"r.yaml: not valid YAML at line 7, column 5: aliases expand this value to more than {MAX_NODES} nodes"
    assert time.perf_counter() - t0 < 5.0  # refused without expanding (depth 9: 387 million leaves)
    d = load(_bomb(4))  # 9^4 leaves: under the bound, shared, not copied
    assert d["encoder_sigma"] is d["a4"]
    assert refused(_bomb(5)).startswith("r.yaml: not valid YAML at line 1, column 1: aliases expand")  # a5 twice
    many = "a: &a 1\nb: [" + ", ".join(["*a"] * (MAX_ALIASES + 1)) + "]\n"
    assert refused(many).startswith("r.yaml: not valid YAML at line 2, column ")
    assert f"more than {MAX_ALIASES} aliases" in refused(many)
    assert len(load("a: &a 1\nb: [" + ", ".join(["*a"] * MAX_ALIASES) + "]\n")["b"]) == MAX_ALIASES


def test_show_costs_no_more_than_its_limit():
    value = [1] * 9
    for _ in range(12):  # 9^13 leaves, shared as aliases share them
        value = [value] * 9
    tracemalloc.start()
    t0 = time.perf_counter()
    text = show(value)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert text.startswith("[[[[[[[[[[[[[1, 1, 1") and len(text) <= 60, text
    assert elapsed < 0.1 and peak < 1 << 20, (elapsed, peak)
    assert show("s" * 10**7) == "'" + "s" * 56 + "..."
    assert show(10**100000).startswith("<an integer of")
    assert show({"a": [1, {"b": None}], "c": (1.5,)}) == "{'a': [1, {'b': None}], 'c': (1.5,)}"
    assert show([]) == "[]" and show(True) == "True" and show(-0.01) == "-0.01"


def test_the_dialect():
    d = load("a: 1e-4\nb: 2E+3\nc: 1.0e-4\nd: 12\ne: yes\nf: 0o17\ng: 1:30\nh: '1e-4'\n")
    assert d == {"a": 1e-4, "b": 2000.0, "c": 1e-4, "d": 12, "e": True, "f": "0o17", "g": 90, "h": "1e-4"}
    assert load("") is None


def test_files_are_read_through_safeio(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_bytes(b"duration: 1\nduration: 2\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: not valid YAML at line 2, column 1: duplicate key 'duration'"):
        load_text(read_text(p, "scenario", ScenarioError), p, ScenarioError)
    p.write_bytes(b"\xff\xfe")
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_text(read_text(p, "scenario", ScenarioError), p, ScenarioError)
