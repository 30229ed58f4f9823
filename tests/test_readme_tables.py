"""The README's tables are the commands' own: the blocks have the generated tables' form, the
bench block is what ``make bench`` wrote into ``benchmarks/README.md``, and the copier
(``benchmarks/readme.py``) replaces a block exactly, leaving everything else byte for byte."""
from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace

import pytest

from helpers import ROOT
from iscr_fusion.cli.demo import LABELS, RANKED_HEADER, summary_markdown, table_markdown
from iscr_fusion.cli.demo_design import DESIGN_HEADER, METHODS


def load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


readme = load("readme")
run_all = load("run_all")
bench_ros = load("bench_ros")
bench_tune = load("bench_tune")
README = (ROOT / "README.md").read_text()
BENCH_README = (ROOT / "benchmarks" / "README.md").read_text()


def fake_evaluations() -> dict[str, SimpleNamespace]:
    """Evaluation-like objects for every method of the demo, with distinct made-up errors."""
    def ev(rms: float) -> SimpleNamespace:
        return SimpleNamespace(tip_position=SimpleNamespace(rms=rms, mean=0.8 * rms, max=3 * rms),
                               tip_orientation=SimpleNamespace(rms=rms / 4), nees_position=2.5 + rms / 10,
                               coverage_tip_2sigma=0.7, expected_coverage_2sigma=0.7385)
    return {k: ev(1.0 + i) for i, k in enumerate(LABELS)}


META = {"robot": "iscr", "scenario": "tip_load", "duration": 2.0, "rate": 50.0, "seed": 0, "states": 100}


def fake_summary() -> str:
    evs = fake_evaluations()
    design = ["## Routing design", "", DESIGN_HEADER, "|---|---:|---:|---:|---|---:|---:|---:|---:|",
              *(f"| {robot} | 8 | 8/10 | 11.13 / 13.68 | {m} | 9.85 | 28.21 | 2.67 | 79% |"
                for robot in ("default", "designed") for m in METHODS.values()), ""]
    return summary_markdown(evs, {k: 0.5 for k in evs}, META) + "\n" + "\n".join(design)


def generated_demo_table() -> str:
    return table_markdown(fake_summary(), 12.0)


def generated_design_table() -> str:
    return table_markdown(fake_summary(), 12.0, DESIGN_HEADER)


def table_rows(text: str) -> list[list[str]]:
    return [readme.cells(line) for line in text.splitlines() if line.startswith("|")]


def check_caption(text: str) -> None:
    first = text.splitlines()[0]
    assert first.startswith("Measured by `iscr-fusion demo` on ") and "the whole demo took" in first
    assert "s of CPU. Robot `" in first


def check_demo_form(text: str) -> None:
    lines = text.splitlines()
    check_caption(text)
    rows = table_rows(text)
    assert next(line for line in lines if line.startswith("|")) == RANKED_HEADER
    head, sep, body = rows[0], rows[1], rows[2:]
    assert len(sep) == len(head) == 9 and all(set(c) <= set("-:") for c in sep)
    assert body and all(len(r) == len(head) for r in body)
    assert [int(r[0]) for r in body] == list(range(1, len(body) + 1))
    assert {r[1] for r in body} <= set(LABELS.values())
    rms = [float(r[2]) for r in body]
    assert rms == sorted(rms)


def check_design_form(text: str) -> None:
    check_caption(text)
    rows = table_rows(text)
    assert text.splitlines()[2] == DESIGN_HEADER
    head, body = rows[0], rows[2:]
    assert len(rows[1]) == len(head) == 9 and all(len(r) == len(head) for r in body)
    assert [(r[0], r[4]) for r in body] == [(robot, m) for robot in ("default", "designed") for m in METHODS.values()]
    assert all(float(r[5]) > 0 and r[8].endswith("%") for r in body)


def test_the_generated_tables_have_their_form():
    check_design_form(generated_design_table())
    assert table_rows(generated_design_table())[2:] == table_rows(fake_summary().split("## Routing design")[1])[2:]

    text = generated_demo_table()
    check_demo_form(text)
    assert len(table_rows(text)) == 2 + len(LABELS)
    assert "2 s at 50 Hz, seed 0; 100 strings messages." in text.splitlines()[0]


def test_the_readme_demo_blocks_are_demo_tables():
    check_demo_form(readme.block(README, readme.DEMO))
    check_design_form(readme.block(README, readme.DESIGN))


@pytest.mark.parametrize("name, script", [(readme.ROS, bench_ros), (readme.TUNE, bench_tune)])
def test_the_readme_copied_blocks_are_what_their_benchmark_wrote(name, script):
    begin, end = readme.COPIED[name]
    assert (begin, end) == (script.BEGIN, script.END)
    a, b = readme.between(BENCH_README, begin, end, "benchmarks/README.md")
    text = readme.block(README, name)
    assert text == BENCH_README[a:b].strip("\n")
    assert text.startswith(f"Measured with `benchmarks/{Path(script.__file__).name} ")
    assert text.splitlines()[2] == script.HEADER
    rows = table_rows(text)
    width = script.HEADER.count("|") - 1
    assert len(rows[0]) == len(rows[1]) == width and rows[2:] and all(len(r) == width for r in rows[2:])
    if script is bench_ros:
        assert all(r[0] in ("at most 30 Hz", "every estimate") for r in rows[2:])
    else:
        assert {r[0].split(",")[0] for r in rows[2:]} == {"EKF", "smoother"}


def bench_header(with_baseline: bool) -> list[str]:
    head = run_all.table([], {} if with_baseline else None, "REF").splitlines()[0]
    return readme.cells(head)


def test_the_readme_bench_block_is_what_make_bench_wrote():
    text = readme.block(README, readme.BENCH)
    assert text == readme.bench_aims(BENCH_README)
    assert text.splitlines()[0].startswith("Measured with `make bench")
    rows = table_rows(text)
    head = rows[0]
    baseline = any(c.startswith("baseline ") for c in head)
    expected = bench_header(baseline)
    if baseline:
        expected = [c if not c.startswith("baseline ") else head[3] for c in expected]
    assert head == expected
    aim = head.index("aim")
    assert rows[2:] and all(len(r) == len(head) and r[aim] for r in rows[2:])


def test_bench_aims_keeps_the_rows_with_an_aim():
    rows = [{"group": "g", "what": "a", "note": "", "value": 2.0, "unit": "s", "aim": "< 3", "key": "a"},
            {"group": "g", "what": "b", "note": "", "value": 5.0, "unit": "s", "aim": None, "key": "b"},
            {"group": "g", "what": "c", "note": "n", "value": 4.0, "unit": "s", "aim": "< 3", "key": "c"}]
    text = f"intro\n{readme.BENCH_BEGIN}\n\nMeasured with x.\n\n{run_all.table(rows, None, None)}\n\n{readme.BENCH_END}\n"
    got = readme.bench_aims(text).splitlines()
    assert got[0] == "Measured with x." and got[1] == ""
    assert [readme.cells(r)[1] for r in got[4:]] == ["a", "c (n)"]
    assert [readme.cells(r)[-1] for r in got[4:]] == ["yes", "no"]


def outside(text: str) -> list[str]:
    """``text`` cut at every block: what lies outside the blocks, in order."""
    names = (readme.DEMO, readme.DESIGN, readme.BENCH, readme.ROS, readme.TUNE)
    cuts = sorted((text.index(m), k) for n in names for k, m in enumerate(readme.markers(n)))
    out, at = [], 0
    for pos, k in cuts:
        if k == 0:
            out.append(text[at:pos])
        else:
            at = pos
    return [*out, text[at:]]


def test_the_copier_replaces_the_block_exactly(tmp_path):
    copy = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", copy)
    demo = tmp_path / "demo_output"
    demo.mkdir()
    table, design = generated_demo_table(), generated_design_table()
    (demo / "table.md").write_text(table)
    (demo / "design_table.md").write_text(design)
    # one block: the new README is the old one with that block's content replaced, nothing else
    assert readme.main(["--readme", str(copy), "--demo", str(demo / "table.md"), "--only", "demo"]) == 0
    start, end = readme.markers(readme.DEMO)
    a, b = README.index(start) + len(start), README.index(end)
    assert copy.read_text() == README[:a] + "\n" + table + README[b:]
    # every block from its sources: everything outside the blocks unchanged
    bench = tmp_path / "bench.md"
    bench.write_text(BENCH_README)
    assert readme.main(["--readme", str(copy), "--demo", str(demo), "--bench", str(bench)]) == 0
    new = copy.read_text()
    assert outside(new) == outside(README)
    assert readme.block(new, readme.DEMO) == table.strip("\n")
    assert readme.block(new, readme.DESIGN) == design.strip("\n")
    for name in (readme.BENCH, readme.ROS, readme.TUNE):
        assert readme.block(new, name) == readme.block(README, name)
    # a second copy changes nothing
    assert readme.main(["--readme", str(copy), "--demo", str(demo), "--bench", str(bench)]) == 0
    assert copy.read_text() == new


def test_replace_block_touches_nothing_else():
    text = "a\n<!-- x:start -->\nold\nlines\n<!-- x:end -->\nb\n"
    assert readme.replace_block(text, "x", "\nnew\n\n") == "a\n<!-- x:start -->\nnew\n<!-- x:end -->\nb\n"
    assert readme.replace_block("<!-- x:start --><!-- x:end -->", "x", "t") == "<!-- x:start -->\nt\n<!-- x:end -->"


@pytest.mark.parametrize("text", ["no markers", "<!-- x:end -->\n<!-- x:start -->",
                                  "<!-- x:start -->\n<!-- x:start -->\n<!-- x:end -->"])
def test_a_bad_block_is_an_error(text):
    with pytest.raises(readme.ReadmeError):
        readme.replace_block(text, "x", "t")


def test_a_missing_source_is_one_line_and_the_readme_is_untouched(tmp_path, capsys):
    copy = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", copy)
    assert readme.main(["--readme", str(copy), "--demo", str(tmp_path / "nowhere"),
                        "--bench", str(ROOT / "benchmarks" / "README.md")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "make demo" in err
    assert copy.read_text() == README
    (tmp_path / "t.md").write_text("| not | a demo table |\n")
    assert readme.main(["--readme", str(copy), "--demo", str(tmp_path / "t.md"), "--only", "demo"]) == 2
    assert copy.read_text() == README


def test_every_readme_table_is_a_generated_block():
    # no table typed in by hand: every table row of the README lies inside one of the copier's blocks
    names = (readme.DEMO, readme.DESIGN, readme.BENCH, readme.ROS, readme.TUNE)
    spans = [(README.index(readme.markers(n)[0]), README.index(readme.markers(n)[1])) for n in names]
    at, loose = 0, []
    for line in README.splitlines(keepends=True):
        if line.startswith("|") and not any(a < at < b for a, b in spans):
            loose.append(line.strip())
        at += len(line)
    assert not loose, loose
