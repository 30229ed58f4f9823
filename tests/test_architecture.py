"""The layout's dependency rule and the absence of import cycles, read from the source (ast).

Layers, each importing only from layers below it:
``cli`` -> {``viz``, ``io``, ``evaluation``, ``simulation``, ``ros``} -> ``estimation`` ->
``kinematics`` -> ``parallel`` (the execution engine, which raises ``errors``) -> the helpers
(``errors``, ``conventions``, ``resources``, ``safeio``, ``yamlio``, ``_typing``, ``_version``).  Nothing
imports ``cli`` (but the entry point ``__main__``); the package root re-exports the public API (lazily)
from the layers; siblings of the
middle layer do not import each other, but ``viz`` draws ``evaluation``'s metric objects;
``estimation`` never imports ``io``; ``factors`` imports
only ``estimation``/``kinematics`` and only the smoother imports it.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from helpers import ROOT

PKG = ROOT / "iscr_fusion"
HELPERS = {"errors", "conventions", "resources", "safeio", "yamlio", "_typing", "_version"}
MIDDLE = {"viz", "io", "evaluation", "simulation", "ros"}
SIBLING_EDGES = {("viz", "evaluation")}  # plots draw the metric objects; evaluation never imports viz
RANK = {**{h: 0 for h in HELPERS}, "parallel": 0.5, "kinematics": 1, "estimation": 2, **{m: 3 for m in MIDDLE}, "cli": 4}


def modules() -> dict[str, Path]:
    out = {}
    for root in (PKG, ROOT / "factors"):
        for f in root.rglob("*.py"):
            if "data" in f.relative_to(ROOT).parts:
                continue
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def imports_of(name: str, path: Path) -> set[str]:
    """Every project module a module imports (absolute or relative, at any depth of the file)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = package.split(".")
                base = ".".join(pkg[: len(pkg) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    mods = modules()
    return {m for m in found if m in mods}


def layer(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "factors":
        return "factors"
    return parts[1] if len(parts) > 1 else "iscr_fusion"


def graph() -> dict[str, set[str]]:
    return {name: imports_of(name, path) for name, path in modules().items()}


def violations(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in g.items():
        src = layer(mod)
        for dep in deps:
            dst = layer(dep)
            if dep == mod or src == dst:
                continue
            if mod == "iscr_fusion.__main__" and dst == "cli":
                continue
            if src == "iscr_fusion":  # the package root is the public facade: it re-exports, never the cli
                ok = dst != "cli"
            elif src == "factors":
                ok = dst in ("kinematics", "estimation") or dst in HELPERS
            elif dst == "factors":
                ok = mod == "iscr_fusion.estimation.smoother"
            elif dst == "cli":
                ok = False
            elif src in MIDDLE and dst in MIDDLE:
                ok = (src, dst) in SIBLING_EDGES
            else:
                ok = RANK.get(dst, 99) < RANK.get(src, -1)
            if not ok:
                bad.append(f"{mod} imports {dep}")
    return sorted(bad)


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in g:
        if v not in index:
            visit(v)
    return out


def package_imports_ignored(g: dict[str, set[str]]) -> dict[str, set[str]]:
    """A module importing a sibling through its package ``__init__`` is an import of that package:
    keep the edges, but a package's ``__init__`` re-exporting its own modules is no cycle."""
    return {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in g.items()}


def test_dependency_rule_holds():
    assert violations(graph()) == []


def test_no_import_cycles():
    assert cycles(package_imports_ignored(graph())) == []


@pytest.mark.parametrize("edge,expected", [
    (("iscr_fusion.estimation.tracker", "iscr_fusion.io.bags"), "iscr_fusion.estimation.tracker imports"),
    (("iscr_fusion.kinematics.robot", "iscr_fusion.estimation.models"), "iscr_fusion.kinematics.robot imports"),
    (("iscr_fusion.io.bags", "iscr_fusion.cli.common"), "iscr_fusion.io.bags imports iscr_fusion.cli.common"),
    (("iscr_fusion.simulation.simulate", "iscr_fusion.io.bags"), "iscr_fusion.simulation.simulate imports"),
    (("iscr_fusion.estimation.tracker", "factors.measurement"), "iscr_fusion.estimation.tracker imports factors"),
])
def test_the_checks_catch_a_violation(edge, expected):
    g = graph()
    g[edge[0]] = g[edge[0]] | {edge[1]}
    assert any(v.startswith(expected) for v in violations(g))


def test_the_checks_catch_a_cycle():
    g = graph()
    g["iscr_fusion.kinematics.lie"] = g["iscr_fusion.kinematics.lie"] | {"iscr_fusion.kinematics.robot"}
    assert any("iscr_fusion.kinematics.lie" in c and "iscr_fusion.kinematics.robot" in c
               for c in cycles(package_imports_ignored(g)))
