"""The checkout itself: no merge left conflict markers in a tracked file, and .ci/run parses
(one did once, and CI stopped at its line 5 before any test ran)."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(rb"^(<{7} |={7}$|>{7} )", re.M)


def tracked() -> list[Path]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    return [ROOT / p for p in out.stdout.decode().split("\0") if p]


def test_no_conflict_markers():
    bad = [str(p.relative_to(ROOT)) for p in tracked()
           if p.is_file() and p.suffix != ".png" and MARKER.search(p.read_bytes())]
    assert bad == [], f"merge conflict markers in {bad}"


def test_ci_script_parses():
    r = subprocess.run(["bash", "-n", str(ROOT / ".ci" / "run")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
