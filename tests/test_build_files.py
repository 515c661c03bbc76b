"""The generated build files as a user runs them: the Makefile with make (default target the
static library, no forced -Werror), the CMakeLists.txt with cmake (Release by default, each
source compiled once, install with an exported target another project finds), and the
cross-compilation report for a Cortex-M7 (`ahc build --target cortex-m7`)."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from harness.cli import main
from harness.compiled.build import CFLAGS, call_graph, worst_stack
from harness.compiled.generate import example_dir

NAME = "planar3_line_ne"
GOOD = "0.5 -1.0 -0.6 0 0 0 10\n"


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A copy of the generated directory (make builds inside it)."""
    out = tmp_path_factory.mktemp("src") / NAME
    shutil.copytree(example_dir(NAME, tmp_path_factory.mktemp("gen")), out,
                    ignore=shutil.ignore_patterns("build"))
    return out


def _run(cmd, **kw):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=300, **kw)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))}\n{res.stdout}\n{res.stderr}"
    return res


def test_makefile_default_is_the_static_library_without_werror(source):
    text = (source / "Makefile").read_text()
    rules = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    assert "-Werror" not in rules and "-fPIC" in rules
    _run(["make", "-C", source])
    built = sorted(p.name for p in (source / "build").iterdir())
    assert built == sorted([f"lib{NAME}.a", f"{NAME}.o", f"{NAME}_casadi.o", f"{NAME}_traj.o"])
    # the rest, warning-free with -Werror as the CI of a user would
    res = _run(["make", "-C", source, "shared", "loop", f"CFLAGS={' '.join(CFLAGS)}"])
    assert "warning" not in res.stderr
    assert (source / "build" / f"lib{NAME}.so").is_file()
    loop = _run([source / "build" / f"{NAME}_loop"], input=GOOD * 2)
    assert len(loop.stdout.splitlines()) == 2


_CONSUMER = f"""cmake_minimum_required(VERSION 3.13)
project(consumer C)
find_package({NAME} CONFIG REQUIRED)
add_executable(consumer main.c)
target_link_libraries(consumer PRIVATE {NAME}::{NAME})
"""
_MAIN = f"""#include <stdio.h>
#include "{NAME}.h"
int main(void)
{{
    static {NAME}_state s;
    int st = {NAME}_init(&s, NULL);
    printf("%d %s\\n", st, {NAME}_version());
    return st;
}}
"""


def test_cmake_release_object_library_install_and_export(source, tmp_path):
    cmake = shutil.which("cmake")
    assert cmake, "cmake not found: apt-get install cmake (.ci/run installs it)"
    b, prefix = tmp_path / "b", tmp_path / "prefix"
    _run([cmake, "-S", source, "-B", b, f"-DCMAKE_INSTALL_PREFIX={prefix}",
          f"-D{NAME}_WERROR=ON"])
    cache = (b / "CMakeCache.txt").read_text()
    assert re.search(r"^CMAKE_BUILD_TYPE:STRING=Release$", cache, re.M)
    res = _run([cmake, "--build", b, "--", "VERBOSE=1"])
    for src in (f"{NAME}.c", f"{NAME}_casadi.c", f"{NAME}_traj.c"):     # compiled once each
        compiles = [line for line in res.stdout.splitlines()
                    if " -c " in line and line.rstrip().endswith(f"/{src}")]
        assert len(compiles) == 1, (src, compiles)
    assert "warning" not in res.stdout + res.stderr
    _run([cmake, "--install", b])
    assert (prefix / "include" / NAME / f"{NAME}.h").is_file()
    consumer = tmp_path / "consumer"
    consumer.mkdir()
    (consumer / "CMakeLists.txt").write_text(_CONSUMER)
    (consumer / "main.c").write_text(_MAIN)
    _run([cmake, "-S", consumer, "-B", consumer / "b", f"-DCMAKE_PREFIX_PATH={prefix}"])
    _run([cmake, "--build", consumer / "b"])
    out = _run([consumer / "b" / "consumer"]).stdout
    assert out.startswith("0 ahc ")


def test_step_stages_have_no_null_tests_and_roles_keep_them(source):
    """The step passes every argument and result of its stages, so the main file drops CasADi's
    per-element NULL tests and its header says so; the roles, which verify calls with NULL for
    outputs it does not read, keep them."""
    c = (source / f"{NAME}_casadi.c").read_text()
    assert f"{NAME}_law(" in c and not re.search(r"arg\[\d+\]\?|if \(res\[", c)
    assert "no pointer of arg or res may be NULL" in (source / f"{NAME}_casadi.h").read_text()
    roles = (source / f"{NAME}_roles.c").read_text()
    assert re.search(r"arg\[\d+\]\?", roles) and "if (res[" in roles


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc is not installed (.ci/run installs it)")
def test_cortex_m7_cross_build_reports_size_and_stack(source, tmp_path, capsys):
    out = tmp_path / "m7"
    assert main(["build", str(source), "--target", "cortex-m7", "--build-dir", str(out)]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert f"wrote {out / 'report.json'}" in printed and '"worst_case_bytes"' in printed
    assert "-mfpu=fpv5-d16" in report["flags"] and "-Werror" in report["flags"]
    assert set(report["objects"]) == {f"{NAME}.o", f"{NAME}_casadi.o", f"{NAME}_traj.o"}
    assert report["total"]["code"] > 1000 and report["total"]["data"] == 0 \
        and report["total"]["bss"] == 0                 # no globals: the state is the caller's
    st = report["stack"]
    assert st["function"] == f"{NAME}_step" and st["deepest_path"][0] == st["function"]
    # the CasADi stage, in the other object, is counted below the step (through step_checked
    # when gcc keeps that static function out of line), whichever chain (it, or the update's
    # projection) is the deepest
    frame, _, calls = call_graph([out / f"{s}.ci" for s in (NAME, f"{NAME}_casadi")])
    via = [f for f in calls[st["function"]] if f.endswith(":step_checked")]
    assert f"{NAME}_law" in calls[via[0] if via else st["function"]]
    law = worst_stack(f"{NAME}_law", frame, calls)[0]
    assert law > 0 and st["worst_case_bytes"] >= frame[st["function"]] + sum(frame[f] for f in via) + law
    assert st["worst_case_bytes"] > st["frame_bytes"] > 0
    assert st["qualifiers"] == ["static"]               # no dynamic stack (VLA, alloca)


def test_host_build_reports_code_size_and_stack(source, tmp_path, capsys):
    """`ahc build` (gcc) writes build/report.json: the generate-time manifest cannot know the
    code size nor NAME_step's stack, which holds the CasADi stages' intermediates."""
    out = tmp_path / "host"
    assert main(["build", str(source), "--build-dir", str(out)]) == 0
    assert "stack" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["target"] == "host" and report["total"]["code"] > 1000
    st = report["stack"]
    # the deepest chain runs below the step: through the CasADi stage or, on x86, the update's
    # projection (and step_checked between, when gcc keeps it out of line)
    path = st["deepest_path"]
    assert path[0] == f"{NAME}_step" and len(path) >= 2
    assert any(f.endswith(("_law", "_law_tau", "_project")) for f in path[1:])
    assert st["worst_case_bytes"] > st["frame_bytes"] > 0
    assert st["qualifiers"] == ["static"]


def test_state_holds_only_the_work_the_exported_c_uses(source):
    """CasADi's C reports sz_w = 0 (its intermediates are locals): no w[] in the state, the
    state's members sized by the header's macros, the manifest's work bytes the pointers."""
    from codegen.emit.casadi_c import work_sizes
    c = (source / f"{NAME}_casadi.c").read_text()
    sizes = [work_sizes(c, f"{NAME}_{stage}") for stage in ("law", "law_tau")]
    assert all(s["w"] == 0 and s["iw"] == 0 for s in sizes)
    h = (source / f"{NAME}.h").read_text()
    struct = h[h.index(f"typedef struct {NAME}_state"):h.index(f"}} {NAME}_state;")]
    assert " w[" not in struct and " iw[" not in struct
    assert not re.search(r"\[\d{2,}\]", struct), "a member sized by a bare number"
    assert f"theta[2 * {NAME}_NP]" in struct and f"arg[{NAME}_WORK_ARG]" in struct
    man = json.loads((source / "manifest.json").read_text())
    assert man["bytes"]["work"] == 8 * max(s["arg"] for s in sizes) \
        + 8 * max(s["res"] for s in sizes)


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc is not installed (.ci/run installs it)")
def test_cortex_m4f_cross_build_of_a_float_controller(source, tmp_path):
    """build.real = "float" for a single-precision FPU: warning-free with -Wdouble-promotion
    (no double arithmetic), size and stack reported; a double directory is refused."""
    from codegen.emit import example_spec, generate_c
    from codegen.model import build as build_model
    from harness.compiled.generate import sample_desired
    mdl = build_model(example_spec(NAME).with_overrides(['build.real="float"']))
    out = generate_c(mdl, tmp_path / "single", sample_desired(mdl))
    rep = tmp_path / "m4f"
    assert main(["build", str(out), "--target", "cortex-m4f", "--build-dir", str(rep)]) == 0
    report = json.loads((rep / "report.json").read_text())
    assert "-mfpu=fpv4-sp-d16" in report["flags"] and "-Wdouble-promotion" in report["flags"]
    assert report["total"]["code"] > 1000 and report["stack"]["worst_case_bytes"] > 0
    assert main(["build", str(source), "--target", "cortex-m4f"]) == 2
