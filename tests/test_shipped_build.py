"""What a user runs (issue 13 item 8): the generated Makefile (make) and CMakeLists.txt (cmake)
build the library and the loop, and give the same controller as `ahc build`; the CLI's
generate-c -> build -> verify and simulate --controller c work end to end, and the C run of
simulate matches the Python one.

cmake is needed here: the test skips without it, except where AHC_REQUIRE_CMAKE=1 (.ci/run sets
it, after installing cmake) makes a missing cmake a failure.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness.cli import main
from harness.compiled.build import cached_build, read_manifest
from harness.compiled.cload import CLibrary
from harness.compiled.generate import example_dir

EXAMPLE = "planar3_line_le_desired"     # the largest planar3 sources: the regressor table too
# The same sources and the same compiler: the libraries must agree to rounding. make uses the
# same flags as `ahc build` (bit-identical in practice); cmake's default build type has no -O2,
# which may reorder nothing on x86-64 but is not promised to: 1e-12 relative leaves room for it.
TOL_SAME_SOURCES = 1e-12


def _run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    """A copy of the committed example (building inside generated/ would litter it)."""
    src = example_dir(EXAMPLE, tmp_path_factory.mktemp("gen"))
    dst = tmp_path_factory.mktemp("shipped") / EXAMPLE
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("build"))
    return dst


@pytest.fixture(scope="module")
def reference_build(sources, tmp_path_factory):
    return cached_build(sources, tmp_path_factory.getbasetemp().parent / "ahc-builds")


def _loop_input(directory: Path, ticks: int) -> str:
    """ticks samples of q, dq, f at nominal_q (on the line to 1e-5 m), at rest, f = 10 N."""
    man = read_manifest(directory)
    q = man["spec"]["robot"]["nominal_q"]
    line = " ".join(repr(float(x)) for x in [*q, *([0.0] * len(q)), 10.0])
    return "\n".join([line] * ticks) + "\n"


def _same_controller(shared: Path, loop: Path, ref, directory: Path) -> None:
    """The library at `shared` steps like the reference build; its loop prints what the
    reference loop prints."""
    man = read_manifest(directory)
    q = np.array(man["spec"]["robot"]["nominal_q"])
    rng = np.random.default_rng(4)
    a, b = CLibrary(directory, shared).controller(), CLibrary(directory, ref.shared).controller()
    for k in range(5):
        dq = 0.1 * rng.standard_normal(q.size)
        f = [10.0 + rng.standard_normal()]
        sa, ta = a.step_raw(q, dq, f)
        sb, tb = b.step_raw(q, dq, f)
        assert sa == sb == 0
        np.testing.assert_allclose(ta, tb, rtol=TOL_SAME_SOURCES, atol=0)
    np.testing.assert_allclose(a.theta, b.theta, rtol=TOL_SAME_SOURCES, atol=0)
    text = _loop_input(directory, 20)
    outs = [_run([str(exe), "-n", "20"], input=text) for exe in (loop, ref.loop)]
    for res in outs:
        assert res.returncode == 0, res.stderr
    rows = [np.array([[float(x) for x in line.split()] for line in res.stdout.splitlines()])
            for res in outs]
    assert rows[0].shape == (20, q.size + 1) and np.all(rows[0][:, -1] == 0)
    np.testing.assert_allclose(rows[0], rows[1], rtol=TOL_SAME_SOURCES, atol=0)


def test_generated_makefile_builds_the_same_controller(sources, reference_build, tmp_path):
    work = tmp_path / "make"
    shutil.copytree(sources, work)
    res = _run(["make", "-C", str(work), "static", "shared", "loop"])
    assert res.returncode == 0, res.stdout + res.stderr
    assert "warning" not in res.stderr.lower(), res.stderr
    out = work / "build"
    for f in (f"lib{EXAMPLE}.a", f"lib{EXAMPLE}.so", f"{EXAMPLE}_loop"):
        assert (out / f).is_file(), f
    _same_controller(out / f"lib{EXAMPLE}.so", out / f"{EXAMPLE}_loop", reference_build, work)
    assert _run(["make", "-C", str(work), "clean"]).returncode == 0
    assert not (out / f"lib{EXAMPLE}.so").exists()


def test_generated_cmakelists_builds_the_same_controller(sources, reference_build, tmp_path):
    if shutil.which("cmake") is None:
        if os.environ.get("AHC_REQUIRE_CMAKE") == "1":
            pytest.fail("cmake is not installed but AHC_REQUIRE_CMAKE=1 (CI) requires it")
        pytest.skip("cmake is not installed")
    build = tmp_path / "cmake-build"
    res = _run(["cmake", "-S", str(sources), "-B", str(build), "-DCMAKE_C_COMPILER=gcc"])
    assert res.returncode == 0, res.stdout + res.stderr
    res = _run(["cmake", "--build", str(build), "-j", "2"])
    assert res.returncode == 0, res.stdout + res.stderr
    assert "warning" not in (res.stdout + res.stderr).lower()
    for f in (f"lib{EXAMPLE}.a", f"lib{EXAMPLE}.so", f"{EXAMPLE}_loop"):
        assert (build / f).is_file(), f
    _same_controller(build / f"lib{EXAMPLE}.so", build / f"{EXAMPLE}_loop", reference_build,
                     sources)


def test_cli_end_to_end(tmp_path, capsys, monkeypatch):
    """`ahc generate-c`, `build`, `verify`, then `simulate --controller c` against
    `simulate --controller python` (planar3-line, sampled sensor, 0.2 s): the C run is the
    Python run to verify's closed-loop tolerance (1e-6 relative), and both are real runs."""
    monkeypatch.chdir(tmp_path)
    short = ["--set", "trajectory.duration=0.2"]
    assert main(["generate-c", "planar3-line", "-o", "out/p3", *short]) == 0
    assert (tmp_path / "out/p3/manifest.json").is_file()
    assert main(["build", "out/p3"]) == 0
    assert (tmp_path / "out/p3/build/libplanar3_line.so").is_file()
    capsys.readouterr()
    code = main(["verify", "out/p3", "--samples", "20", "--steps", "20", "--duration", "0.05"])
    out = capsys.readouterr().out
    assert code == 0 and "all checks passed" in out, out
    runs = {}
    for who in ("c", "python"):
        code = main(["simulate", "planar3-line", "--controller", who, "--sensor", "sampled",
                     "--duration", "0.2", "--quiet", "--json", f"{who}.json"])
        assert code == 0, capsys.readouterr().err
        runs[who] = json.loads((tmp_path / f"{who}.json").read_text())
    assert runs["c"]["meta"]["controller"] == "c" and runs["python"]["meta"]["controller"] == \
        "python"
    assert runs["c"]["summary"]["samples"] == 201 and not runs["c"]["summary"]["diverged"]
    for key in ("q", "dq", "tau", "theta", "f"):
        c, py = np.array(runs["c"]["series"][key]), np.array(runs["python"]["series"][key])
        assert c.shape == py.shape and c.shape[0] == 201, key
        err = np.linalg.norm(c - py, axis=-1) / np.maximum(np.linalg.norm(py, axis=-1), 1e-6)
        assert err.max() < 1e-6, (key, err.max())
    assert np.abs(np.array(runs["c"]["series"]["tau"])).max() > 1.0     # not an idle run
