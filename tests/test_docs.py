"""The hand-written docs point at things that exist: every repository path named in README.md and
docs/architecture.md is a file or folder of the checkout, and every `module.name` of the README's
code-name table is defined at the top level of the codegen module its row names. (The generated
docs, docs/paper-claims.md and docs/benchmarks.md, are rewritten by their generators.)"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "docs/architecture.md"]
PATH = re.compile(r"(?<![\w./-])((?:codegen|harness|templates|tests|docs|generated)/[\w./-]*\w)")


def paths_in(text: str) -> set[str]:
    return {m.rstrip(".") for m in PATH.findall(text)}


@pytest.mark.parametrize("doc", DOCS)
def test_every_path_named_exists(doc):
    text = (ROOT / doc).read_text()
    found = paths_in(text)
    assert len(found) > 5                       # the pattern sees the paths at all
    missing = sorted(p for p in found if not (ROOT / p).exists())
    assert missing == [], f"{doc} names paths that do not exist: {missing}"


def test_path_pattern():
    assert paths_in("see harness/oracle/plant.py, and `codegen/emit/`.") == \
        {"harness/oracle/plant.py", "codegen/emit"}
    assert paths_in("out/demo/panda_plane.png") == set()


def _top_level_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
    return names


def test_code_names_of_the_readme_table_exist():
    """Rows like "| `dynamics.rnea`, `mass_matrix` | ... | codegen/dynamics.py |": a dotted name
    module.name (module a codegen module) must be defined in codegen/<module>.py, and that file
    must be in the row."""
    text = (ROOT / "README.md").read_text()
    table = text[text.index("## Code names and the paper's equations"):]
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    assert len(rows) > 10
    checked = 0
    for row in rows:
        names = re.findall(r"`(\w+)\.(\w+)`", row.split("|")[1])
        for module, name in names:
            path = ROOT / "codegen" / f"{module}.py"
            if not path.is_file():          # a spec field (gains.K_fi), not a module
                continue
            assert f"codegen/{module}.py" in row, row
            assert name in _top_level_names(path), f"{module}.{name} is not in {path.name}"
            checked += 1
    assert checked >= 8
