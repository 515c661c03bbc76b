"""The module map of docs/architecture.md, checked: every import of every module under codegen/
and harness/ (parsed with ast, imports inside functions and importlib.import_module("...")
included, relative imports resolved) runs with the arrows, and no import cycle exists. The
checker is also run on synthetic modules that break each rule, so it cannot pass by seeing
nothing."""
from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# codegen's pipeline, upstream first; a module imports only modules earlier in this list
# (emit/ is one stage: its own modules are ordered by the cycle check).
CODEGEN_ORDER = ["spec", "robot", "spatial", "kinematics", "dynamics", "ne", "constraint",
                 "reduced", "model", "laws", "emit"]
CODEGEN_BASE = {"codegen", "codegen.errors"}          # importable from anywhere

# harness layers: layer -> the harness layers it may import (besides itself and codegen)
HARNESS = {
    "oracle": set(),
    "compiled": {"oracle"},
    "sim": {"oracle", "compiled"},
    "studies": {"oracle", "compiled", "sim"},
    "bench": {"oracle", "compiled", "sim"},
    "numerics": set(),                                 # the environment numpy loads in
    "cli": {"numerics", "oracle", "compiled", "sim", "studies", "bench", "demo"},
    "demo": {"oracle", "compiled", "sim", "studies", "bench"},
    "": set(),                                         # harness/__init__.py
}
# codegen.estimates, limits, status: data from the spec (numpy only, no graph), shared on purpose
ORACLE_CODEGEN = {"codegen", "codegen.errors", "codegen.spec", "codegen.robot",
                  "codegen.estimates", "codegen.limits", "codegen.status"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, tuple[Path, str]]:
    """module name -> (path, source) for every .py file of codegen/ and harness/."""
    out = {}
    for pkg in ("codegen", "harness"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[module_name(path)] = (path, path.read_text())
    return out


@functools.lru_cache(maxsize=None)
def _nodes(source: str) -> tuple:
    return tuple(ast.walk(ast.parse(source)))


def imports_of(name: str, source: str, is_package: bool, known: set[str]) -> set[str]:
    """Absolute names a module imports; `from P import x` counts P.x too when P.x is a module."""
    package = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in _nodes(source):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in known)
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)):
            found.add(node.args[0].value)
    return found


def _codegen_stage(mod: str) -> int | None:
    parts = mod.split(".")
    return CODEGEN_ORDER.index(parts[1]) if len(parts) > 1 and parts[1] in CODEGEN_ORDER \
        else None


def _harness_layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def violations(modules: dict[str, tuple[Path, str]]) -> list[str]:
    """Every import against docs/architecture.md's arrows, as 'importer -> imported: rule'."""
    known = set(modules)
    graph, bad = {}, []
    for name, (path, src) in modules.items():
        deps = imports_of(name, src, path.name == "__init__.py", known)
        # Python imports a module's parent packages before it anyway: no edge to those
        graph[name] = {d for d in deps if d in known and d != name
                       and not name.startswith(d + ".")}
        for dep in sorted(deps):
            top = dep.split(".")[0]
            if name.startswith("codegen"):
                if top in ("harness", "tests"):
                    bad.append(f"{name} -> {dep}: codegen never imports {top}")
                if top == "pinocchio" and name != "codegen.robot":
                    bad.append(f"{name} -> {dep}: only codegen.robot imports Pinocchio")
                if top == "codegen" and dep not in CODEGEN_BASE:
                    here, there = _codegen_stage(name), _codegen_stage(dep)
                    if here is not None and there is not None and there > here:
                        bad.append(f"{name} -> {dep}: against the pipeline order")
            elif name.startswith("harness"):
                layer = _harness_layer(name)
                if layer == "oracle":
                    if top == "casadi":
                        bad.append(f"{name} -> {dep}: the oracle never imports casadi")
                    if top == "codegen" and dep not in ORACLE_CODEGEN:
                        bad.append(f"{name} -> {dep}: the oracle uses only "
                                   f"{', '.join(sorted(ORACLE_CODEGEN))} of codegen")
                if top == "harness":
                    other = _harness_layer(dep)
                    if other and other != layer and other not in HARNESS.get(layer, set()):
                        bad.append(f"{name} -> {dep}: harness.{layer} may not import "
                                   f"harness.{other}")
    bad += [f"import cycle: {' -> '.join(c)}" for c in _cycles(graph)]
    return bad


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The back edges of a depth-first search, each as the cycle it closes."""
    out, state = [], {}

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                out.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    return out


def test_the_checker_sees_the_real_imports():
    mods = all_modules()
    known = set(mods)
    assert {"codegen.laws", "codegen.emit.generate", "harness.oracle.reference",
            "harness.compiled.verify", "harness.sim.simulate", "harness.bench.run",
            "harness.studies.claims", "harness.cli"} <= known
    path, src = mods["harness.compiled.verify"]
    deps = imports_of("harness.compiled.verify", src, False, known)
    assert {"harness.oracle.controllers", "harness.compiled.build", "codegen.model"} <= deps
    path, src = mods["codegen.emit"]
    assert "codegen.emit.generate" in imports_of("codegen.emit", src, True, known)
    path, src = mods["harness.sim.simulate"]     # a lazy import inside a function counts
    assert "harness.compiled.cload" in imports_of("harness.sim.simulate", src, False, known)


def test_no_module_imports_against_the_arrows():
    assert violations(all_modules()) == []


BREAKS = {
    "codegen.spatial": ("from harness.oracle import reference\n", "never imports harness"),
    "codegen.dynamics": ("from .laws import Law\n", "against the pipeline order"),
    "codegen.kinematics": ("import pinocchio\n", "only codegen.robot imports Pinocchio"),
    "harness.oracle.loop": ("def f():\n    import casadi\n", "never imports casadi"),
    "harness.oracle.plant": ("from codegen.dynamics import rnea\n", "the oracle uses only"),
    "harness.oracle.trajectory": ("from ..sim import plots\n",
                                  "harness.oracle may not import harness.sim"),
    "harness.sim.plots": ("from harness.studies import boundary\n",
                             "harness.sim may not import harness.studies"),
    "harness.compiled.build": ("import importlib\nimportlib.import_module('harness.sim.plots')\n",
                               "harness.compiled may not import harness.sim"),
    "harness.studies.boundary": ("from harness.bench import chains\n",
                                 "harness.studies may not import harness.bench"),
    "harness.bench.chains": ("from harness.studies import claims\n",
                             "harness.bench may not import harness.studies"),
    "codegen.constraint": ("from . import model\n", "import cycle"),
}


@pytest.mark.parametrize("module", list(BREAKS))
def test_the_checker_flags_an_import_against_an_arrow(module):
    mods = all_modules()
    extra, message = BREAKS[module]
    path, src = mods[module]
    mods[module] = (path, src + "\n" + extra)
    found = violations(mods)
    assert any(message in v and v.startswith(module) or
               (message == "import cycle" and v.startswith("import cycle") and module in v)
               for v in found), found
