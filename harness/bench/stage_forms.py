"""Two forms of the NE step (paper's law) measured before building them, docs/benchmarks.md
"Stop 28": the instructions of the CasADi stages through the project's own emitter
(`casadi_c.export`, gcc -O3 -march=native -mno-avx512f -ffp-contract=fast; the stages are
straight-line code, so the count `objdump` shows is the count executed) and callgrind's count
of vector kernels (stage_forms.c).

- `now`: NAME_law + NAME_law_tau as generated.
- `kernel`: the first stage without the links' W products (it hands over W's nonzeros, J_j e2,
  S_dep^(j) and E s instead), the torque stage only the inward pass over F_j and tau1; the
  kernels k1, k2 of stage_forms.c form the products.
- `fused`: one stage, the gradient update inside (y = -dt R g, tau from theta + y), no `mid`;
  in CasADi's order and scheduled bottom up.

    python -m harness.bench.stage_forms panda chain8 chain16 chain32
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from unittest import mock

import casadi as ca
import numpy as np

from codegen import adaptation, constraint, dynamics, laws, ne
from codegen import spatial as sp
from codegen.emit import casadi_c
from codegen.model import build as build_model

from . import cases
from .driver import COUNT_EXTRA

SX = ca.SX
KERNELS = Path(__file__).with_name("stage_forms.c")
FLAGS = ("-O3", "-march=native", *COUNT_EXTRA, "-ffp-contract=fast", "-std=c99")


def static_count(fn: ca.Function, work: Path, reduction: bool = False) -> int:
    """Instructions of fn's stage in the object gcc makes of its exported C."""
    name = f"f_{fn.name()}"
    fn = ca.Function(name, fn.sx_in(), fn.call(fn.sx_in()))
    c, h = casadi_c.export(name, [fn], reductions=frozenset({name} if reduction else ()))
    (work / f"{name}.c").write_text(c)
    (work / f"{name}_casadi.h").write_text(h)
    subprocess.run(["gcc", *FLAGS, "-I", str(work), "-c", f"{name}.c"], cwd=work, check=True)
    dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", f"{name}.o"], cwd=work,
                         capture_output=True, text=True, check=True).stdout
    counts, fun = {}, None
    for line in dis.splitlines():
        if m := re.match(r"^[0-9a-f]+ <(.*)>:$", line):
            fun = m.group(1)
        elif re.match(r"^ +[0-9a-f]+:\t", line):
            counts[fun] = counts.get(fun, 0) + 1
    return max(counts.values())


def _kernel_recursive(model, q, dq, sig, mu, pd):
    """laws._recursive with the W products left out: g holds what the kernels read."""
    links = ne.forward(model.robot, q, dq, sig["dqr"], sig["ddqr"], mu, sig["X"] @ sig["s"])
    Ws = dynamics.link_regressors(links)
    _, e2 = laws._adapt_vectors(model, sig, sig["E"])
    dep = model.part.dep[0]
    out, ws, us = [], [], []
    w, u = (SX.zeros(3), SX.zeros(3)), None
    for j, (lk, W) in enumerate(zip(links, Ws)):
        w = sp.add(sp.motion_to_child(lk.R, lk.p, w), sp.scale(e2[j], lk.S))   # J_j e2
        out += [W.nz[k] for k in range(W.nnz())]
        ws.append(sp.vec6(w))
        if j >= dep:
            u = (ca.DM(lk.S[0]), ca.DM(lk.S[1])) if j == dep else sp.motion_to_child(lk.R, lk.p, u)
            us.append(sp.vec6(u))
    g = ca.vertcat(*out, *ws, *us, sig["E"] @ sig["s"])
    return g, laws._Recursion(links, Ws, laws._rest(model, sig, pd))


def _kernel_torque(model, rec, theta):
    """laws._recursive_torque from the link forces F_j and tau1 (the kernels' outputs)."""
    n = len(rec.links)
    cut, syms, vals = laws._cut([lk.R for lk in rec.links] + [lk.p for lk in rec.links]
                                + [rec.rest])
    lc = [replace(lk, R=R, p=p) for lk, R, p in zip(rec.links, cut[:n], cut[n:2 * n])]
    F, tau1 = SX.sym("F", 6 * n), SX.sym("tau1", model.r)
    forces = [(F[6 * j:6 * j + 3], F[6 * j + 3:6 * j + 6]) for j in range(n)]
    bottom = dynamics.inward_pass(lc, forces)[model.part.ind]
    tau = constraint.scatter_rows(model.part, tau1, bottom) + cut[2 * n]
    msym, mval = laws._used(tau, syms, vals)
    return tau, ca.vertcat(msym, F, tau1), mval


def _fused(model, st: laws.Step) -> ca.Function:
    main = st.main
    ins = [SX.sym(main.name_in(i), main.sparsity_in(i)) for i in range(main.n_in())]
    out = dict(zip(main.name_out(), main(*ins)))
    rate = np.diag(adaptation.gain(laws.adaptation_data(model), 1.0 / model.spec["controller.rate"]))
    idx = [10 * k + i for k in st.updated for i in range(10)]
    theta = ins[4]
    y = -(ca.DM(rate[idx]) * out["g"][idx])
    theta_next = SX(theta)
    theta_next[idx] = theta[idx] + y
    res = [y, theta_next[idx], st.torque(theta_next, out["mid"]), out["phi"], out["phi1_sv"],
           out["z_next"]]
    return ca.Function("fused", ins, ca.cse([ca.densify(x) for x in res]))


def kernel_counts(n: int, dep: int, work: Path) -> tuple[float, float] | None:
    """callgrind's instructions a call of k1 and k2 for n links, dependent joint dep; None
    without valgrind."""
    if shutil.which("valgrind") is None:
        return None
    exe = work / f"kernels{n}"
    subprocess.run(["gcc", *FLAGS, f"-DNL={n}", f"-DDEP={dep}", str(KERNELS), "-o", str(exe)],
                   check=True)
    calls, out = 1000, []
    for k in ("k1", "k2"):
        res = subprocess.run(["valgrind", "--tool=callgrind", f"--toggle-collect={k}",
                              f"--callgrind-out-file={work / 'callgrind.out'}", str(exe),
                              str(calls)], capture_output=True, text=True, check=True)
        out.append(int(re.search(r"Collected : (\d+)", res.stderr).group(1)) / calls)
    return out[0], out[1]


def measure(robot: str, work: Path) -> dict:
    case = cases.load_case(robot, work)
    model = build_model(case.spec.with_overrides(
        ['controller.scheme="ne"', *cases.CONFIGS["paper"][1]]))
    if len(model.part.dep) != 1:
        raise SystemExit(f"{robot}: the kernels are written for one dependent joint")
    st = laws.step_function(model, "now")
    rec = {"robot": robot, "n": model.n,
           "now": (static_count(st.main, work), static_count(st.torque, work, True))}
    # the kernel form is laws.step_function with the two recursion halves swapped: patched for
    # this one call rather than a hook in the law for a study
    with mock.patch.object(laws, "_recursive", _kernel_recursive), \
            mock.patch.object(laws, "_recursive_torque", _kernel_torque), \
            mock.patch.object(laws, "_nonzero_links", lambda g: []):
        kst = laws.step_function(model, "kernel")
    rec["kernel"] = (static_count(kst.main, work), static_count(kst.torque, work, True))
    rec["kernels"] = kernel_counts(model.n, model.part.dep[0], work)
    fused = _fused(model, st)
    rec["fused"] = (static_count(fused, work), static_count(fused, work, True))
    return rec


def main(robots: list[str]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for robot in robots:
            r = measure(robot, Path(tmp))
            now, ker, kk = sum(r["now"]), sum(r["kernel"]), r["kernels"]
            line = (f"{robot} (n = {r['n']}): stages now {r['now'][0]} + {r['now'][1]} = {now}; "
                    f"without the W products {r['kernel'][0]} + {r['kernel'][1]} = {ker}")
            if kk is not None:
                line += (f"; kernels {kk[0]:.0f} + {kk[1]:.0f}; change "
                         f"{ker + kk[0] + kk[1] - now:+.0f}")
            print(line + f"; fused {r['fused'][0]} ({r['fused'][1]} scheduled bottom up)",
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or ["panda"])
