"""What CONTRIBUTING claims of the code, checked on the code.

* mypy is strict on the whole package: ``strict = true`` in ``[tool.mypy]`` over ``iscr_fusion``
  and ``factors``, and no override turns a strict flag off;
* every ``# type: ignore`` names its error code and says why;
* no docstring carries a measured timing (those belong to ``benchmarks/``);
* no text cites a module that does not exist (``iscr_fusion.models``);
* no docstring is misplaced (a string statement that documents nothing, as ``MAX_OUTER``'s was).
"""
from __future__ import annotations

import ast
import itertools
import re
import sys
from pathlib import Path

import pytest

from helpers import ROOT

if sys.version_info >= (3, 11):
    import tomllib
else:  # the test extra installs tomli there
    import tomli as tomllib

PACKAGES = ("iscr_fusion", "factors")
STRICT_FLAGS = {
    # what mypy's --strict turns on (mypy --help); an override setting one of them to its lax value relaxes strict
    "warn_unused_configs": True, "disallow_any_generics": True, "disallow_subclassing_any": True,
    "disallow_untyped_calls": True, "disallow_untyped_defs": True, "disallow_incomplete_defs": True,
    "check_untyped_defs": True, "disallow_untyped_decorators": True, "warn_redundant_casts": True,
    "warn_unused_ignores": True, "warn_return_any": True, "no_implicit_reexport": True,
    "strict_equality": True, "extra_checks": True, "strict": True, "ignore_errors": False,
}
IGNORE_REASON_EXEMPT = ("iscr_fusion/cli/",)
"""cli/ is being retyped on its own branch (issue 20, typed options): its two ``type: ignore[code]``
lines have codes but no reasons yet; drop this exemption when that branch is merged."""


def sources() -> list[Path]:
    return [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py")) if "data" not in p.relative_to(ROOT).parts]


def mypy_config() -> dict[str, object]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]


def test_mypy_is_strict_on_the_whole_package():
    cfg = mypy_config()
    assert cfg.get("strict") is True
    assert set(cfg["files"]) >= set(PACKAGES)
    for o in cfg.get("overrides", []):
        relaxed = {k: v for k, v in o.items() if k in STRICT_FLAGS and v != STRICT_FLAGS[k]}
        assert not relaxed, f"override {o['module']} relaxes strict: {relaxed}"
        if o.get("ignore_missing_imports"):  # only third-party modules may be declared unannotated
            mods = [o["module"]] if isinstance(o["module"], str) else o["module"]
            assert not [m for m in mods if m.split(".")[0] in PACKAGES], mods


IGNORE = re.compile(r"#\s*type:\s*ignore(?P<code>\[[a-z-]+(?:,\s*[a-z-]+)*\])?(?P<rest>.*)$")


def type_ignores(text: str) -> list[tuple[int, str, str]]:
    """``(line, code, reason)`` of each ``# type: ignore`` (code ``""`` when none is named)."""
    out = []
    for i, line in enumerate(text.splitlines(), 1):
        if (m := IGNORE.search(line)) is not None:
            out.append((i, m["code"] or "", m["rest"].strip().lstrip("#").strip()))
    return out


def test_type_ignore_parser_sees_code_and_reason():
    assert type_ignores("x = f()  # type: ignore[no-untyped-call]  # rclpy is unannotated") == [
        (1, "[no-untyped-call]", "rclpy is unannotated")]
    assert type_ignores("x = f()  # type: ignore") == [(1, "", "")]
    assert type_ignores("y = 1\nx = f()  # type: ignore[arg-type]") == [(2, "[arg-type]", "")]


def test_every_type_ignore_names_its_code_and_reason():
    bad = []
    for p in sources():
        rel = p.relative_to(ROOT).as_posix()
        for line, code, reason in type_ignores(p.read_text()):
            if not code or (not reason and not rel.startswith(IGNORE_REASON_EXEMPT)):
                bad.append(f"{rel}:{line}")
    assert not bad, "type: ignore without an error code or a reason: " + ", ".join(bad)


TIMING = re.compile(
    r"(?<![\w^.])\d[\d,]*(?:\.\d+)?(?:e-?\d+)?\s?(?:us|µs|ms|s|secs?|seconds?|min|minutes?)(?![\w/^(])(?!\s*/)"
    r"|\b(?:x|times)\s+(?:faster|slower|the cost|as long)\b|(?<![\w.])\d[\d.]*\s?x\s+(?:faster|slower)\b"
    r"|\bupd/s\b|\bsmp/s\b")
"""A number with a unit of time, or a speed ratio."""
PARAMETERS = (
    # fixed values of the design, not measurements: (module, phrase)
    ("iscr_fusion/evaluation/metrics.py", "samples 1 s apart"),
    ("iscr_fusion/io/udp.py", "paced in bursts of 1 ms"),
    ("iscr_fusion/conventions.py", "stamp + 1 ms"),
    ("iscr_fusion/estimation/clock.py", "2^31 - 1 s changes nothing"),  # the one bad packet
    ("iscr_fusion/estimation/clock.py", "is implausible [ns] (1 s)"),  # the plausibility bounds
    ("iscr_fusion/estimation/clock.py", "is implausible [ns] (10 s)"),
    ("iscr_fusion/ros/diagnostics.py", "stamped more than 1 s ahead of it"),  # the same bounds
    ("iscr_fusion/ros/diagnostics.py", "or 10 s behind is dropped"),
    ("iscr_fusion/ros/play.py", "its default is 3 s"),
    ("iscr_fusion/ros/play.py", "to 3 s by default"),
    ("iscr_fusion/simulation/scenario.py", "``factor`` times faster"),  # the scenario's speed-up key
)


def docstrings(path: Path) -> list[tuple[int, str]]:
    """``(line, text)`` of every line of every docstring (module, class, function) and every
    attribute docstring (a string statement after an assignment) of ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        body = getattr(node, "body", None)
        if not isinstance(body, list):
            continue
        for s in body:
            if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) and isinstance(s.value.value, str):
                out += [(s.lineno + j, line) for j, line in enumerate(s.value.value.splitlines())]
    return out


def timings(rel: str, text: str) -> list[str]:
    for module, phrase in PARAMETERS:
        if module == rel:
            text = text.replace(phrase, "")
    return [m.group(0) for m in TIMING.finditer(text)]


@pytest.mark.parametrize("text, found", [
    ("the update takes about 8 us of the ~50 us", ["8 us", "50 us"]),
    ("49.9 s against 6.5 s for 3,001 estimates", ["49.9 s", "6.5 s"]),
    ("3.2x faster than before; 7,100 upd/s; 8 times the cost", ["3.2x faster", "upd/s", "times the cost"]),
    ("1.5 ms less CPU", ["1.5 ms"]),
    ("process_sigma in 1/m/sqrt(s), rad/s^1.5, x = 2 s / L - 1, stamps in [0, 2^31 s)", []),
    ("a timeout [s]; 3 segments; 30 frames per second [Hz]", []),
])
def test_timing_pattern(text, found):
    assert timings("x.py", text) == found


def test_no_measured_timings_in_docstrings():
    bad = []
    for p in sources():
        rel = p.relative_to(ROOT).as_posix()
        for line, text in docstrings(p):
            bad += [f"{rel}:{line}: {t!r} in {text.strip()!r}" for t in timings(rel, text)]
    assert not bad, "measured timings belong to benchmarks/:\n" + "\n".join(bad)


def test_the_allowed_parameters_are_still_there():
    # a phrase that no longer exists would silently allow a timing elsewhere in its module
    for module, phrase in PARAMETERS:
        assert phrase in " ".join(t for _, t in docstrings(ROOT / module)), (module, phrase)


def defined(path: Path) -> set[str]:
    """Names a module defines or imports at its top level (``if`` and ``try`` blocks included)."""
    names: set[str] = set()
    stack = list(ast.parse(path.read_text()).body)
    while stack:
        n = stack.pop()
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
        elif isinstance(n, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in n.names}
        elif isinstance(n, (ast.Assign, ast.AnnAssign)):
            for t in n.targets if isinstance(n, ast.Assign) else [n.target]:
                names |= {x.id for x in ast.walk(t) if isinstance(x, ast.Name)}
        elif isinstance(n, (ast.If, ast.Try)):
            stack += n.body + n.orelse + getattr(n, "finalbody", []) + [
                s for h in getattr(n, "handlers", []) for s in h.body]
    return names


def resolves(dotted: str) -> bool:
    """Whether ``dotted`` (``iscr_fusion.a.b.Name...``) names a package or module of the tree, or a
    name defined or imported at the top of the module (or package) it reaches (read from the source,
    nothing imported); what follows that name (an attribute of a class) is not checked."""
    here = ROOT
    for part in dotted.split("."):
        if here.is_dir() and (here / part / "__init__.py").exists():
            here = here / part
        elif here.is_dir() and (here / f"{part}.py").exists():
            here = here / f"{part}.py"
        else:
            module = here / "__init__.py" if here.is_dir() else here
            return here != ROOT and module.exists() and part in defined(module)
    return True


def test_resolves():
    assert resolves("iscr_fusion.kinematics.segment.Segment") and resolves("iscr_fusion.estimation.models")
    assert resolves("iscr_fusion.Robot") and resolves("iscr_fusion.io")
    assert not resolves("iscr_fusion.models") and not resolves("iscr_fusion.segment.Segment")
    assert not resolves("iscr_fusion.kinematics.segment.NoSuchName")


def test_no_text_cites_a_missing_module():
    # CHANGELOG.md is history: it names modules as they were then
    texts = [*sources(), *(p for p in ROOT.glob("*.md") if p.name != "CHANGELOG.md"), *(ROOT / "docs").glob("*.md"),
             ROOT / "datasets" / "README.md", *(ROOT / "benchmarks").glob("*.py"), ROOT / "benchmarks" / "README.md"]
    bad = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p in texts
           for m in re.finditer(r"\biscr_fusion(?:\.[A-Za-z_]\w*)+", p.read_text()) if not resolves(m.group(0))]
    assert not bad, "cites a module that does not exist: " + ", ".join(sorted(set(bad)))


def misplaced_strings(source: str) -> list[int]:
    """Lines of string statements that document nothing: neither the first statement of a module,
    class or function (its docstring) nor right after an assignment (an attribute docstring)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        body = getattr(node, "body", None)
        if not isinstance(body, list):
            continue
        for prev, s in itertools.pairwise(body):
            if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) and isinstance(s.value.value, str) \
                    and not isinstance(prev, (ast.Assign, ast.AnnAssign)):
                out.append(s.lineno)
    return out


def test_misplaced_string_pattern():
    # the form tune.py once had: MAX_OUTER's docstring after REGATE's, leaving MAX_OUTER without one
    assert misplaced_strings('MAX_OUTER = 5\nREGATE = 10\n"""R."""\n"""M."""\ndef f():\n    pass\n"""x"""\n') == [4, 7]
    assert misplaced_strings('"""module"""\nX = 1\n"""X."""\nclass A:\n    """A."""\n    y: int = 0\n    """y."""\n') == []


def test_no_misplaced_docstrings():
    bad = [f"{p.relative_to(ROOT)}:{line}" for p in sources() for line in misplaced_strings(p.read_text())]
    assert not bad, "a string statement that documents nothing (a misplaced docstring?): " + ", ".join(bad)
