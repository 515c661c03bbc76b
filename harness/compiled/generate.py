"""`ahc generate-c SPEC [-o DIR]` and `ahc regen`: the harness side of C generation. It samples
the desired trajectory (harness.trajectory, with q1d = Omega(q2d) from the reference) and hands
the arrays to codegen.emit, which never imports the harness."""
from __future__ import annotations

import argparse
import functools
import hashlib
import os
import pickle
import sys
from pathlib import Path

import casadi as ca
import numpy as np

from codegen import __version__, stability
from codegen import spec as spec_mod
from codegen.emit import Desired, generate_all, generate_c
from codegen.emit.generate import MAX_TABLE_MB, desired_steps, renamed, resolve_output
from codegen.errors import SpecError
from codegen.memo import Kept
from codegen.model import Model, build
from harness.oracle.reference import OMEGA_TOL, Reference
from harness.oracle.trajectory import Trajectory, check_limits, off_surface


def _checkout_generated() -> Path | None:
    """generated/ of the source checkout this package runs from; None in an installed package
    (there is no committed generated/ beside it then)."""
    root = Path(__file__).resolve().parents[2]
    return root / "generated" if (root / "pyproject.toml").is_file() else None


GENERATED = _checkout_generated()
STABILITY_CACHE = Path(os.environ.get("AHC_CACHE", Path.home() / ".cache" / "ahc")) / "stability"


def reference_of(model: Model) -> Reference:
    return Reference(model.robot, model.surfaces, model.part.dep, model.part.ind)


def sample_desired(model: Model, duration: float | None = None) -> Desired:
    """Desired samples at t_k = k / rate over [0, duration] (default trajectory.duration).

    q2d and its derivatives and f_d come from the reference trajectory
    (harness.oracle.trajectory, all samples in one pass); the rest of the desired state in one
    vectorised pass (`_completion`): q1d = Omega(q2d) by Newton warm-started from the sample
    before, with the reference's stopping rule, as Trajectory.desired does; dq_d = X dq2d,
    ddq_d = X ddq2d + [F dq2d; 0]. The same numbers as the per-sample reference to rounding
    (tests/test_generate.py compares). Cached by spec, robot and duration."""
    sp = model.spec
    T = sp["trajectory.duration"] if duration is None else duration
    return _SAMPLES.get((sp.digest, model.robot.digest(), float(T)), lambda: _sample(model, T))


_SAMPLES = Kept(8)     # (spec, robot, duration) -> Desired; a few, for regen, the bench


NEWTON_STEPS = 6        # at most, per sample from the previous one's q1 (2 or 3 are taken)


def _sample(model: Model, T: float) -> Desired:
    sp = model.spec
    traj = Trajectory(sp, reference_of(model))
    N = desired_steps(T, sp["controller.rate"])
    t = np.arange(N) / sp["controller.rate"]
    d = traj.derivatives(t)                                       # (N, 4, m)
    force = traj.force_d(t)                                       # (N, r)
    q2, dq2, ddq2 = d[:, 0], d[:, 1], d[:, 2]
    guess = np.asarray(sp["robot.nominal_q"], float)[model.part.dep]
    q1, q, dq, ddq, phi = _complete(_completion(model), guess, q2.T, dq2.T, ddq2.T)
    worst = float(np.max(np.abs(phi))) if N else 0.0
    if not worst <= 1e-10:
        # a q2d outside the joint limits is the likelier cause, and names the field to change
        # (the dependent joints' columns NaN: no comparison flags them)
        q_ind = np.full((N, model.n), np.nan)
        q_ind[:, model.part.ind] = q2
        check_limits(model.robot, t, q_ind, np.zeros_like(q_ind))
        # else where the per-sample reference finds no point on the surface, as `ahc simulate`
        # says it (check_trajectory)
        for tk in t:
            try:
                traj.desired(float(tk))
            except SpecError:
                raise off_surface(tk) from None
        raise SpecError(f"trajectory: Omega(q2d) did not converge (|phi| = {worst:.2e} m)")
    check_limits(model.robot, t, q.T, dq.T)  # as `ahc simulate` refuses it (check_trajectory)
    return Desired(q2d=q2, dq2d=dq2, ddq2d=ddq2, f_d=force, q_d=q.T, dq_d=dq.T, ddq_d=ddq.T)


CHUNK = 1000    # samples a mapaccum call: CasADi builds one over 1000 (loops of 10 nested) in
#                 0.03 s, one over 10,001 (a 10 s trajectory at 1 kHz) in 0.29 s


def _complete(one: ca.Function, guess, *inputs) -> list[np.ndarray]:
    """`one` over all the samples (columns of inputs), its first output fed back as the next
    sample's first input: mapaccum, CHUNK samples a call."""
    N = inputs[0].shape[1]
    outs, acc, fns = [], guess, {}
    for a in range(0, N, CHUNK):
        k = min(CHUNK, N - a)
        if k not in fns:
            fns[k] = one.mapaccum("complete_all", k, 1)
        res = [x.full() for x in fns[k](acc, *(x[:, a:a + k] for x in inputs))]
        acc = res[0][:, -1]
        outs.append(res)
    return [np.hstack(col) for col in zip(*outs)]


def _completion(model: Model) -> ca.Function:
    """One sample: (q1 guess (r,), q2d, dq2d, ddq2d (m,)) -> (q1 (r,), q_d, dq_d, ddq_d (n,),
    phi (r,)), Newton from the guess (the sample before's q1)."""
    from codegen import constraint
    rob, part, m, r = model.robot, model.part, model.m, model.r
    q1, q2, dq2, ddq2 = (ca.SX.sym(k, x) for k, x in (("q1", r), ("q2", m), ("dq2", m),
                                                       ("ddq2", m)))
    qs = ca.SX.sym("q", model.n)
    cq = constraint.constraint_quantities(rob, model.surfaces, part, qs, dq2)
    ddq = cq["X"] @ ddq2 + constraint.scatter_rows(part, cq["F"] @ dq2, ca.SX.zeros(m, 1))
    at_q = ca.Function("at_q", [qs, dq2, ddq2], [cq["dq"], ddq, cq["phi"]])
    # Newton on phi(q1, q2) = 0 with the reference's stopping rule (harness.oracle.reference:
    # stop once max |phi| <= OMEGA_TOL): a step is taken only while the residual is above it
    q1s = ca.SX.sym("q1s", r)
    ph = constraint.phi(rob, model.surfaces, constraint.scatter_rows(part, q1s, q2))
    res = ca.Function("newton", [q1s, q2], [ph, constraint.inv_small(ca.jacobian(ph, q1s)) @ ph])
    q1n = q1
    for _ in range(NEWTON_STEPS):
        phi_k, step = res(q1n, q2)
        q1n = q1n - ca.if_else(ca.mmax(ca.fabs(phi_k)) > OMEGA_TOL, step, ca.SX.zeros(r))
    q = constraint.scatter_rows(part, q1n, q2)
    return ca.Function("complete", [q1, q2, dq2, ddq2], [q1n, q, *at_q(q, dq2, ddq2)])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="a spec file or a built-in example name")
    p.add_argument("-o", "--output", default=None,
                   help="output directory (default generated/NAME); a relative path must "
                        "stay inside the current directory")
    p.add_argument("--name", default=None, help="override the spec's name (a C identifier)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one spec field, e.g. controller.scheme=\"le-online\"")
    p.add_argument("--max-table-mb", type=float, default=MAX_TABLE_MB, metavar="MB",
                   help=f"largest embedded trajectory + regressor table, MB of arrays "
                        f"(default {MAX_TABLE_MB:g}); refused above it before any sampling")
    p.add_argument("--allow-unstable", action="store_true",
                   help="write the controller even when the design-time check finds the "
                        "sampled closed loop unstable (spectral radius >= 1)")


def command(args) -> int:
    if not 0 < args.max_table_mb < float("inf"):
        raise SpecError(f"--max-table-mb: expected a positive number of MB, got "
                        f"{args.max_table_mb!r}")
    sp = spec_mod.load(args.spec).with_overrides(args.set)
    if args.name:
        sp = renamed(sp, args.name)
    out = args.output or str(Path("generated") / sp.name)
    # A relative -o must stay inside the current directory (no ../ escapes); an absolute one
    # is the user's explicit choice. Checked before any work.
    root = None if Path(out).is_absolute() else Path.cwd()
    resolve_output(out, root)
    model = build(sp)

    def desired():          # after the size budget, before anything is written
        des = sample_desired(model)
        stability_gate(model, des, args.allow_unstable)
        return des
    path = generate_c(model, out, desired, root=root, max_table_mb=args.max_table_mb)
    print(f"wrote {path}")
    if sp["controller.adaptation"] == "gradient":   # long noisy runs: README, "physical"
        print("ahc generate-c: warning: controller.adaptation = \"gradient\" is the paper's "
              "law, whose estimates nothing holds: under sensor noise they drift, and "
              "unmodelled friction can make the loop diverge; \"physical\" is for an arm left "
              "running", file=sys.stderr)
    return 0


def stability_gate(model: Model, desired: Desired, allow_unstable: bool) -> stability.Result:
    """The design-time check of the sampled closed loop (codegen.stability), cached by spec:
    a SpecError at a spectral radius >= 1 (unless allow_unstable), a warning on stderr above
    stability.WARN for an oscillating mode."""
    res = cached_check(model, desired)
    if res.radius >= 1.0 and not allow_unstable:
        raise SpecError(f"{res.line().replace('; stable below 1', '')}: at or above the limit "
                        f"1 the generated loop diverges; lower the gains of that mode "
                        f"({gains_of(res.mode)}) or raise controller.rate, or pass "
                        f"--allow-unstable")
    if res.radius >= 1.0 or res.lightly_damped:
        print(f"ahc generate-c: warning: {res.line()}", file=sys.stderr)
    return res


def gains_of(mode: str) -> str:
    """The gains that shape a mode of the given state block."""
    return {"q2": "gains.K_v, gains.K_p, gains.k_r, gains.mu",
            "dq2": "gains.K_v, gains.k_r, gains.mu",
            "tau_prev": "gains.K_f, gains.K_fi, gains.K_v",
            "theta": "gains.Gamma / gains.sigma_j, gains.gamma_f",
            "z": "gains.K_fi", "comp": "gains.gamma_f, gains.a_f"}.get(mode, "the gains")


@functools.cache
def _codegen_digest() -> str:
    """A hash of codegen's sources: the verdict depends on the law and the check, and one cached
    by an older version of either must not pass for today's (the tool's version number did not
    move when the check began to look at the least-conditioned sample)."""
    h = hashlib.sha256()
    for path in sorted(Path(stability.__file__).parent.rglob("*.py")):
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cached_check(model: Model, desired: Desired) -> stability.Result:
    """stability.check, from the cache when this spec (its fields, the robot's numbers: a URDF
    may change under the same text, the tool's code and CasADi's version) was checked before:
    the check costs seconds for a 7-axis arm."""
    key = hashlib.sha256(f"{model.spec.digest}|{model.robot.digest()}|{__version__}|"
                         f"{_codegen_digest()}|{ca.__version__}".encode()).hexdigest()[:20]
    path = STABILITY_CACHE / f"{key}.pkl"
    if path.is_file():
        try:
            return pickle.loads(path.read_bytes())
        except (OSError, pickle.PickleError, EOFError, AttributeError):
            pass
    res = stability.check(model, desired)
    try:
        STABILITY_CACHE.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps(res))
        os.replace(tmp, path)
    except OSError:
        pass                 # a read-only home: no cache, the check still ran
    return res


def add_regen_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", default=None if GENERATED is None else str(GENERATED),
                   required=GENERATED is None,
                   help="the generated/ directory (default: the checkout's)")


def regen(root: str | Path) -> list[Path]:
    """Regenerate every committed example (codegen.emit.EXAMPLES) under root."""
    return generate_all(root, sample_desired)


def regen_command(args) -> int:
    for path in regen(args.root):
        print(f"wrote {path}")
    return 0


def example_dir(dirname: str, tmp_root: str | Path) -> Path:
    """generated/<dirname> when it is committed, else a fresh generation under tmp_root."""
    if GENERATED is not None and (GENERATED / dirname / "manifest.json").is_file():
        return GENERATED / dirname
    out = Path(tmp_root) / dirname
    if not (out / "manifest.json").is_file():
        from codegen.emit import example_spec
        model = build(example_spec(dirname))
        generate_c(model, out, sample_desired(model))
    return out
