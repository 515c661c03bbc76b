"""The generated C builds warning-free, exports only prefixed symbols, links twice into one
program, runs its loop against the host HAL, and NAME_step survives a sanitized fuzz
(issue 4). Each example is built once per session (harness.build.cached_build)."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import status_codes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codegen.emit import EXAMPLES
from codegen.model import build as build_model
from codegen.spec import parse
from harness.compiled.build import CFLAGS, SANITIZE, build, cached_build, read_manifest
from harness.compiled.cload import CLibrary
from harness.compiled.generate import example_dir
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory

# What NAME_step may return for an initialised state and non-NULL pointers, by name; the codes
# come from the manifest's status table (codegen.emit.manifest.STATUS), never copied here.
STEP_STATUSES = ("OK", "CONTACT_LOST", "ERR_NONFINITE_INPUT", "ERR_CONSTRAINT",
                 "ERR_PHI1_SINGULAR", "ERR_END_OF_TABLE", "ERR_NONFINITE_OUTPUT",
                 "ERR_IMPLAUSIBLE_VELOCITY", "ERR_IMPLAUSIBLE_JUMP", "ERR_IMPLAUSIBLE_FORCE",
                 "ERR_STALE_SENSOR")



@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.getbasetemp().parent / "ahc-builds"


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("gen")
    return {d: example_dir(d, root) for d in EXAMPLES}


@pytest.fixture(scope="module")
def built(sources, cache) -> dict:
    return {d: cached_build(src, cache) for d, src in sources.items()}


def _run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


@pytest.mark.parametrize("dirname", list(EXAMPLES))
def test_every_exported_symbol_is_prefixed(built, dirname):
    b = built[dirname]
    out = _run(["nm", "-g", "--defined-only", str(b.static)]).stdout
    syms = [line.split()[-1] for line in out.splitlines() if len(line.split()) == 3]
    assert syms and all(s.startswith(dirname + "_") for s in syms), \
        [s for s in syms if not s.startswith(dirname + "_")]
    for api in ("state_size", "init", "step", "theta", "status_str", "reset", "version",
                "law", "law_tau"):
        assert f"{dirname}_{api}" in syms
    lib = CLibrary(b.directory, b.shared)       # checks sizes, versions, sizeof(state)
    assert lib.controller().theta.shape == (lib.np,)
    # the role functions are verify's, in lib<NAME>_roles.so only (built on first use)
    for role in ("regressor", "constraint", "E", "ne_torque", "omega"):
        assert f"{dirname}_{role}" not in syms
    lib.call("constraint", np.zeros(lib.nq))
    roles = b.shared.parent / f"lib{dirname}_roles.so"
    out = _run(["nm", "-D", "--defined-only", str(roles)]).stdout
    rsyms = [line.split()[-1] for line in out.splitlines() if len(line.split()) == 3]
    assert rsyms and all(s.startswith(dirname + "_") for s in rsyms), rsyms
    assert {f"{dirname}_{r}" for r in ("regressor", "constraint", "E", "ne_torque",
                                       "omega")} <= set(rsyms)


def _desired_lines(directory: Path, ticks: int) -> str:
    """Input of the host HAL: the desired state itself (on the surface), f = f_d."""
    man = read_manifest(directory)
    sp = parse(man["spec"])
    mdl = build_model(sp)
    traj = Trajectory(sp, Reference(mdl.robot, mdl.surfaces, mdl.part.dep, mdl.part.ind))
    lines = []
    for k in range(ticks):
        d = traj.desired(k / sp["controller.rate"])
        lines.append(" ".join(repr(float(x)) for x in np.concatenate([d["q"], d["dq"],
                                                                       d["force"]])))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("dirname", ["planar3_line_ne", "planar3_line_le_desired"])
def test_status_table_is_the_one_in_the_header_and_status_str(built, dirname):
    """The manifest's status table, the header's NAME_<suffix> macros and NAME_status_str agree
    code for code: every consumer may take the codes from the manifest."""
    b = built[dirname]
    man = read_manifest(b.directory)
    header = (b.directory / f"{dirname}.h").read_text()
    pattern = rf"#define ({dirname}_(?:OK|ERR_\w+|CONTACT_LOST)) \((-?\d+)\)"
    macros = {m: int(c) for m, c in re.findall(pattern, header)}
    assert macros == {v["macro"]: int(code) for code, v in man["status"].items()}
    lib = CLibrary(b.directory, b.shared)
    for code, v in man["status"].items():
        assert lib.status_str(int(code)) == v["message"]
    assert set(STEP_STATUSES) <= set(status_codes(man))


@pytest.mark.parametrize("dirname", ["planar3_line_ne", "planar3_line_le_desired"])
def test_loop_runs_1000_ticks_against_the_host_hal(built, dirname, tmp_path):
    b = built[dirname]
    codes = status_codes(read_manifest(b.directory))
    ok, nonfinite = codes["OK"], codes["ERR_NONFINITE_INPUT"]
    text = _desired_lines(b.directory, 1000)
    res = _run([str(b.loop), "-n", "1000"], input=text, timeout=60)
    assert res.returncode == 0, res.stderr
    rows = [line.split() for line in res.stdout.splitlines()]
    assert len(rows) == 1000 and all(int(r[-1]) == ok for r in rows)
    tau = np.array([[float(x) for x in r[:-1]] for r in rows])
    assert np.all(np.isfinite(tau)) and np.abs(tau).max() > 0
    # files instead of pipes; a NaN sample: safe torque (zeros), fault reported, exit 1
    bad = text.splitlines()[:3]
    bad[2] = "nan " + bad[2].split(" ", 1)[1]
    (tmp_path / "in.txt").write_text("\n".join(bad) + "\n")
    res = _run([str(b.loop), "-i", str(tmp_path / "in.txt"), "-o", str(tmp_path / "out.txt")])
    assert res.returncode == 1 and f"fault {nonfinite}" in res.stderr
    last = (tmp_path / "out.txt").read_text().splitlines()[-1].split()
    assert int(last[-1]) == nonfinite and all(float(x) == 0.0 for x in last[:-1])


_TWO = r"""
#include <stdio.h>
#include <string.h>
#include "planar3_line_ne.h"
#include "planar3_line_le_online.h"
int main(void)
{
    planar3_line_ne_state a, b;
    planar3_line_le_online_state c;
    double q[3] = {0.5, -1.0, -0.6}, dq[3] = {0.0, 0.0, 0.0}, f[1] = {10.0};
    double ta[3], tb[3], tc[3];
    int k;
    if (planar3_line_ne_init(&a, NULL) || planar3_line_ne_init(&b, NULL)
        || planar3_line_le_online_init(&c, NULL)) return 1;
    for (k = 0; k < 50; ++k) {
        int sa = planar3_line_ne_step(&a, q, dq, f, NULL, ta);
        int sc = planar3_line_le_online_step(&c, q, dq, f, NULL, tc);
        if (sa || sc) { printf("status %d %d\n", sa, sc); return 2; }
    }
    for (k = 0; k < 50; ++k) {
        if (planar3_line_ne_step(&b, q, dq, f, NULL, tb)) return 3;
    }
    /* interleaving with another state and another controller changed nothing */
    if (memcmp(ta, tb, sizeof ta) != 0 || memcmp(a.theta, b.theta, sizeof a.theta) != 0) return 4;
    printf("%.17g %.17g\n", ta[0], tc[0]);
    return 0;
}
"""


def test_two_controllers_link_into_one_program(built, tmp_path):
    a, c = built["planar3_line_ne"], built["planar3_line_le_online"]
    (tmp_path / "two.c").write_text(_TWO)
    exe = tmp_path / "two"
    res = _run(["gcc", *CFLAGS, "-I", str(a.directory), "-I", str(c.directory),
                str(tmp_path / "two.c"), str(a.static), str(c.static), "-lm", "-o", str(exe)])
    assert res.returncode == 0 and not res.stderr, res.stderr
    res = _run([str(exe)])
    assert res.returncode == 0, res.stdout
    ta, tc = (float(x) for x in res.stdout.split())
    assert ta != tc


def test_clang_compiles_warning_free(sources, cache):
    """Skipped without clang, except where AHC_REQUIRE_CLANG=1 (.ci/run sets it after
    installing clang): there a missing clang fails."""
    if shutil.which("clang") is None:
        if os.environ.get("AHC_REQUIRE_CLANG") == "1":
            pytest.fail("clang is not installed but AHC_REQUIRE_CLANG=1 (CI) requires it")
        pytest.skip("clang is not installed")
    for d in ("planar3_line_ne", "planar3_line_le_desired"):
        cached_build(sources[d], cache, cc="clang")


def test_a_clang_build_leaves_no_gcc_report_behind(sources, tmp_path):
    """clang has no -fcallgraph-info, so its build writes no report.json; one left in the same
    build directory by a gcc build read as this build's sizes and stack (`ahc build` printed
    it). gcc stands in for clang's side: a sanitized build does not account either."""
    src, out = sources["planar3_line_ne"], tmp_path / "build"
    build(src, out)
    assert (out / "report.json").is_file()
    build(src, out, sanitize=True)
    assert not (out / "report.json").exists() and not list(out.glob("*.su"))


def _exported_output(tmp_path, stem, c, h, main_c, cc="gcc"):
    """stdout of main_c run against the exported stem_casadi.c/.h, compiled with cc under
    CFLAGS (-Werror and the strict warnings)."""
    for name, text in ((f"{stem}_casadi.c", c), (f"{stem}_casadi.h", h), ("main.c", main_c)):
        (tmp_path / name).write_text(text)
    exe = tmp_path / f"{stem}_{cc}"
    res = _run([cc, *CFLAGS, "-I", str(tmp_path), str(tmp_path / f"{stem}_casadi.c"),
                str(tmp_path / "main.c"), "-o", str(exe), "-lm"])
    assert res.returncode == 0, res.stderr
    return _run([str(exe)]).stdout


@pytest.mark.parametrize("real", ["double", "float"])
def test_casadi_truth_values_compile_under_the_strict_warnings(tmp_path, real):
    """CasADi's C uses reals as truth values (if_else, not, and, or) and omits its own header;
    codegen.emit.casadi_c rewrites both, so a graph with all four compiles under -Werror and
    STRICT_WARNINGS (-Wconversion, -Wmissing-prototypes, ...) with gcc, and clang where
    installed, and still computes the same values."""
    import casadi as ca
    from codegen.emit import casadi_c
    x = ca.SX.sym("x", 3)
    y = ca.vertcat(ca.if_else(x[0] > 0, x[1], 0), ca.logic_not(x[0]), ca.logic_and(x[0], x[1]),
                   ca.logic_or(x[1], x[2]))
    f = ca.Function("tv_f", [x], [y])
    c, h = casadi_c.export("tv", [f], real=real)
    assert not re.search(r"\(a\d+\?|\(!a\d+\)|\(a\d+(&&|\|\|)a\d+\)", c), c
    main_c = (
        '#include <stdio.h>\n#include "tv_casadi.h"\n'
        "int main(void) {\n  static const casadi_real xs[4][3] = {{1, 2, 0}, {0, 3, 0}, "
        "{-1, 0, 0}, {0, 0, 0}};\n  casadi_real out[4];\n  int i, k;\n"
        "  for (k = 0; k < 4; ++k) {\n    const casadi_real *arg[1];\n    casadi_real *res[1];\n"
        "    arg[0] = xs[k]; res[0] = out;\n    if (tv_f(arg, res, 0, 0, 0)) return 1;\n"
        '    for (i = 0; i < 4; ++i) printf("%g ", (double)out[i]);\n  }\n  return 0;\n}\n')
    expected = [float(v) for xs in ([1, 2, 0], [0, 3, 0], [-1, 0, 0], [0, 0, 0])
                for v in np.array(f(xs)).ravel()]     # CasADi's own evaluation
    for cc in ("gcc", "clang"):
        if shutil.which(cc) is not None:
            out = _exported_output(tmp_path, "tv", c, h, main_c, cc)
            assert [float(v) for v in out.split()] == expected, out


_SIG = ("static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        "casadi_real* w, int mem) {")


def test_stage_passes_follow_reused_variables():
    """early_stores puts a store behind the latest assignment of its variable before it (a0
    and a1 are each assigned three times); inline_inputs replaces a read variable until it is
    assigned again, and drops what is no longer declared; a line no pass can read raises."""
    from codegen.emit import casadi_c
    body = ["  casadi_real a0, a1, a2;", "  a0=arg[0][0];", "  a2=arg[1][0];",
            "  a1=(a0*a2);", "  a0=(a1+a0);", "  a1=(a0*a1);", "  a0=(a1-a0);",
            "  res[1][0]=a1;", "  res[0][0]=a0;", "  res[0][1]=a2;", "  return 0;"]
    c = "\n".join(["/* before */", _SIG, *body, "}", "/* after */"])
    assert casadi_c.inline_inputs(casadi_c.early_stores(c)).split("\n") == [
        "/* before */", _SIG, "  casadi_real a0, a1;", "  res[0][1]=arg[1][0];",
        "  a1=(arg[0][0]*arg[1][0]);", "  a0=(a1+arg[0][0]);", "  a1=(a0*a1);",
        "  res[1][0]=a1;", "  a0=(a1-a0);", "  res[0][0]=a0;", "  return 0;", "}",
        "/* after */"]
    with pytest.raises(AssertionError, match="cannot rewrite"):
        casadi_c.early_stores(c.replace("  return 0;", "  if (a0) return 1;\n  return 0;"))


def test_read_back_reads_a_stored_value_until_it_is_reassigned():
    """read_back: a use more than `after` statements past the assignment reads the result the
    value was stored to; a nearer use, a literal and a value never stored keep the variable;
    once reassigned, the variable reads its new result."""
    from codegen.emit import casadi_c
    body = ["  casadi_real a0, a1, a2;", "  a0=(arg[0][0]*arg[0][1]);", "  res[0][0]=a0;",
            "  a1=(a0+arg[0][2]);", "  a2=2.;", "  res[0][1]=a2;", "  a1=(a1*a2);",
            "  a0=(a0*a1);", "  res[0][2]=a0;", "  a1=(a0-a1);", "  res[1][0]=a1;",
            "  a1=(a0*arg[0][0]);", "  res[1][1]=a1;", "  return 0;"]
    c = "\n".join([_SIG, *body, "}"])
    want = body[:7] + ["  a0=(res[0][0]*a1);"] + body[8:11] + ["  a1=(res[0][2]*arg[0][0]);"] \
        + body[12:]
    assert casadi_c.read_back(c, 2).split("\n") == [_SIG, *want, "}"]


def test_bottom_up_schedules_a_reduction_in_fewer_variables():
    """bottom_up, on the stage of the Function named only: CasADi's order computes the four
    products first (four values live); from the results back, each sum's operands come just
    before it (three), the literal and the copy are read in place, a result keeps its store.
    harness.studies.pressure reads the same counts."""
    from codegen.emit import casadi_c
    from harness.studies.pressure import pressure
    body = ["  casadi_real a0, a1, a2, a3;", "  a0=(arg[0][0]*arg[0][1]);",
            "  a1=(arg[0][2]*arg[0][3]);", "  a2=(arg[0][4]*arg[0][5]);",
            "  a3=(arg[0][6]*arg[0][7]);", "  a0=(a0+a1);", "  a2=(a2+a3);", "  a1=2.;",
            "  a3=a1;", "  a0=(a0*a2);", "  a0=(a3*a0);", "  res[0][0]=a0;", "  a3=(a2-a1);",
            "  res[0][1]=a3;", "  return 0;"]
    c = "\n".join(["/* f:(x[8])->(y[2]) */", _SIG, *body, "}"])
    assert casadi_c.bottom_up(c, frozenset({"g"})) == c
    before, after = (pressure(x)["f"] for x in (c, casadi_c.bottom_up(c, frozenset({"f"}))))
    assert (before["variables"], before["live_max"]) == (4, 4)
    assert (after["variables"], after["live_max"]) == (3, 3)
    assert casadi_c.bottom_up(c, frozenset({"f"})).split("\n")[2:-1] == [
        "  casadi_real a0, a1, a2;", "  a0=(arg[0][4]*arg[0][5]);", "  a1=(arg[0][6]*arg[0][7]);",
        "  a0=(a0+a1);", "  a1=(arg[0][0]*arg[0][1]);", "  a2=(arg[0][2]*arg[0][3]);",
        "  a1=(a1+a2);", "  a1=(a1*a0);", "  a1=(2.*a1);", "  res[0][0]=a1;", "  a0=(a0-2.);",
        "  res[0][1]=a0;", "  return 0;"]


def test_bottom_up_keeps_a_read_back_after_its_store():
    """A value read back from its result (`read_back`) is no use of the value, but its reader
    must stay after the store. Here the product stored in res[0][0] has no other user, so the
    schedule alone would compute it last, after the statement that reads res[0][0] (xarm7's
    torque stage read the previous call's torque so). And export refuses a stage that reads a
    result before writing it."""
    from codegen.emit import casadi_c
    body = ["  casadi_real a0, a1, a2;", "  a0=(arg[0][0]*arg[0][1]);", "  res[0][0]=a0;",
            "  a1=(arg[0][2]*arg[0][3]);", "  a2=(arg[0][4]*arg[0][5]);", "  a1=(a1+a2);",
            "  a1=(a1*res[0][0]);", "  res[0][1]=a1;", "  return 0;"]
    c = "\n".join(["/* f:(x[6])->(y[2]) */", _SIG, *body, "}"])
    out = casadi_c.bottom_up(c, frozenset({"f"})).split("\n")
    store = next(k for k, ln in enumerate(out) if ln.startswith("  res[0][0]="))
    read = next(k for k, ln in enumerate(out) if "*res[0][0]" in ln)
    assert store < read, "\n".join(out)
    early = [body[0], "  a1=(arg[0][2]*res[0][0]);", "  res[0][1]=a1;", "  res[0][0]=arg[0][0];",
             "  return 0;"]
    with pytest.raises(AssertionError, match="reads a result before it is written"):
        casadi_c.stage_graph(early)


@pytest.mark.parametrize("read_back, reduction", [(None, False), (0, False), (None, True)],
                         ids=["read-back-default", "read-back-0", "bottom-up"])
def test_stage_stores_early_and_reads_in_place(tmp_path, monkeypatch, read_back, reduction):
    """codegen.emit.casadi_c moves each result's store up to its value's assignment, reads
    each argument where it is used and a stored value from its result (the step's spill
    pressure; read_back 0 reads every later use back), and schedules a reduction bottom up.
    On a graph with a value two outputs share, an argument read in several places and
    CasADi's reused variables, the C must compute exactly what CasADi computes, with no
    argument held in a variable and no store apart from its assignment."""
    import casadi as ca
    from codegen.emit import casadi_c
    if read_back is not None:
        monkeypatch.setattr(casadi_c, "READ_BACK", read_back)
    x, z = ca.SX.sym("x", 4), ca.SX.sym("z", 2)
    w = [x[i] * x[(i + 1) % 4] + z[i % 2] for i in range(4)]       # shared by both outputs
    g = ca.vertcat(*[w[i] * w[(i + 2) % 4] - x[0] * z[1] for i in range(4)])
    mid = ca.vertcat(w[3], w[1] / x[2], x[0], ca.fabs(w[0] - z[0]))
    f = ca.Function("es_f", [x, z], [g, mid])
    c, h = casadi_c.export("es", [f], reductions=frozenset({"es_f"} if reduction else ()))
    body = c[c.index("static int"):]
    body = body[:body.index("\n}\n")].split("\n")
    assert not any(re.match(r"  a\d+=arg\[", ln) for ln in body), body
    if read_back == 0:
        assert any(re.match(r"  \S+=.*\bres\[", ln) for ln in body), body
    for i, ln in enumerate(body):
        if m := re.match(r"  res\[\d+\]\[\d+\]=(a\d+);$", ln):
            j = i - 1
            while re.match(r"  res\[", body[j]):
                j -= 1
            assert body[j].startswith(f"  {m.group(1)}="), (ln, body[j])
    main_c = (
        '#include <stdio.h>\n#include "es_casadi.h"\n'
        "int main(void) {\n  static const casadi_real x[4] = {0.3, -1.7, 2.5, 0.9}, "
        "z[2] = {-0.4, 1.1};\n  casadi_real g[4], mid[4];\n  const casadi_real *arg[2];\n"
        "  casadi_real *res[2];\n  int i;\n  arg[0] = x; arg[1] = z; res[0] = g; res[1] = mid;\n"
        "  if (es_f(arg, res, 0, 0, 0)) return 1;\n"
        '  for (i = 0; i < 4; ++i) printf("%.17g %.17g ", g[i], mid[i]);\n  return 0;\n}\n')
    out = _exported_output(tmp_path, "es", c, h, main_c)
    got = np.array(out.split(), dtype=float).reshape(4, 2)
    want = np.hstack([np.array(v) for v in f([0.3, -1.7, 2.5, 0.9], [-0.4, 1.1])])
    np.testing.assert_array_equal(got, want)


_FUZZ = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <string.h>
#include "NAME.h"
/* records on stdin: q dq f (NQ, NQ, NC) use_ref ref (NREF); prints each status; exits 3 if an
 * error status left tau non-zero or changed theta, a status is undocumented (DOCUMENTED: the
 * step statuses, as the header's macros) or a torque exceeds the effort limit (EFFORT). */
static const double effort[NAME_NQ] = {EFFORT};
static int rd(double *x, int n)
{
    int i; char w[64];
    for (i = 0; i < n; ++i) { if (scanf("%63s", w) != 1) return 0; x[i] = strtod(w, NULL); }
    return 1;
}
int main(void)
{
    static NAME_state s;
    static double before[NAME_NP], after[NAME_NP];
    double q[NAME_NQ], dq[NAME_NQ], f[NAME_NC], ref[NAME_NREF], flag, tau[NAME_NQ];
    int i;
    if (NAME_init(&s, NULL) != 0) return 2;
    while (rd(q, NAME_NQ) && rd(dq, NAME_NQ) && rd(f, NAME_NC) && rd(&flag, 1) && rd(ref, NAME_NREF)) {
        int st;
        NAME_theta(&s, before);
        st = NAME_step(&s, q, dq, f, flag > 0.5 ? ref : NULL, tau);
        NAME_theta(&s, after);
        printf("%d\n", st);
        if (!(DOCUMENTED)) return 3;
        for (i = 0; i < NAME_NQ; ++i) if (!(fabs(tau[i]) <= effort[i])) return 3;
        if (st < 0) {
            for (i = 0; i < NAME_NQ; ++i) if (tau[i] != 0.0) return 3;
            if (memcmp(before, after, sizeof before) != 0) return 3;
        }
        if (NAME_status_str(st) == NULL) return 3;
    }
    return 0;
}
"""

_NUMBER = st.one_of(st.floats(-3, 3), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, 1e300, -1e300, 1e-300, float("nan"), float("inf")]))


@pytest.fixture(scope="module")
def fuzzers(sources, cache, tmp_path_factory) -> dict:
    out = {}
    tmp = tmp_path_factory.mktemp("fuzz")
    for d in ("planar3_line_ne", "planar3_line_le_desired"):
        b = cached_build(sources[d], cache, sanitize=True)
        documented = " || ".join(f"st == NAME_{s}" for s in STEP_STATUSES)
        man = read_manifest(b.directory)
        effort = ", ".join(repr(x if x is not None else 1e300) for x in man["limits"]["effort"])
        (tmp / f"{d}.c").write_text(_FUZZ.replace("DOCUMENTED", documented)
                                    .replace("EFFORT", effort).replace("NAME", d))
        exe = tmp / f"fuzz_{d}"
        res = _run(["gcc", *CFLAGS, *SANITIZE, "-I", str(b.directory), str(tmp / f"{d}.c"),
                    str(b.static), "-lm", "-o", str(exe)])
        assert res.returncode == 0 and not res.stderr, res.stderr
        out[d] = (exe, man["dimensions"], status_codes(man))
    return out


@pytest.mark.parametrize("dirname", ["planar3_line_ne", "planar3_line_le_desired"])
def test_fuzz_step_under_sanitizers(fuzzers, dirname):
    exe, dims, codes = fuzzers[dirname]
    documented = {codes[s] for s in STEP_STATUSES}
    width = 2 * dims["nq"] + dims["nc"] + 1 + dims["nref"]
    nominal = [0.5, -1.0, -0.6]      # on the line to 1e-5 m: such records pass the checks
    seen = set()

    @settings(max_examples=150, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(st.tuples(st.lists(_NUMBER, min_size=width, max_size=width),
                              st.booleans()), min_size=1, max_size=8))
    def run(records):
        lines = []
        for nums, near in records:
            if near:   # near the working point, so that some steps pass the checks
                nums = [x if abs(x) < 10 else 0.0 for x in nums]
                nums[:3] = nominal
            lines.append(" ".join(repr(float(x)) for x in nums))
        res = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True,
                             text=True, timeout=30)
        assert res.returncode == 0, (res.returncode, res.stderr[-2000:])
        assert "runtime error" not in res.stderr and "Sanitizer" not in res.stderr
        statuses = [int(x) for x in res.stdout.split()]
        assert len(statuses) == len(records) and set(statuses) <= documented
        seen.update(statuses)

    run()
    # the fuzz reached both the law and the guards
    assert {codes["OK"], codes["ERR_NONFINITE_INPUT"], codes["ERR_CONSTRAINT"]} <= seen, seen


def test_decimated_table_interpolates_linearly(tmp_path, cache):
    """table.decimation = 4: sample k between stored samples is their linear interpolation;
    the step with ref = NULL equals the step given that interpolated ref explicitly."""
    from codegen import spec
    from codegen.emit import generate_c
    from harness.compiled.generate import sample_desired
    sp = spec.load("planar3-line").with_overrides(["table.decimation=4"])
    mdl = build_model(sp)
    des = sample_desired(mdl, 0.05)
    b = cached_build(generate_c(mdl, tmp_path / "dec", des), cache)
    lib = CLibrary(b.directory, b.shared)
    assert lib.manifest["table"]["steps"] == 51
    ref_all = np.hstack([des.q2d, des.dq2d, des.ddq2d, des.f_d])
    k = 6                                   # between stored samples 4 and 8, halfway
    want = ref_all[4] + 0.5 * (ref_all[8] - ref_all[4])
    q, dq, f = mdl.nominal_q, np.zeros(3), np.array([10.0])
    a, c = lib.controller(), lib.controller()
    a.seek(k)
    st_a, tau_a = a.step_raw(q, dq, f, None)
    st_c, tau_c = c.step_raw(q, dq, f, want)
    assert st_a == st_c == 0
    np.testing.assert_allclose(tau_a, tau_c, rtol=1e-14, atol=1e-12)
    assert not np.allclose(want, ref_all[k], rtol=0, atol=1e-9)   # it is an interpolation
