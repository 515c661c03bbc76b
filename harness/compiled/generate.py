"""`ahc generate-c SPEC [-o DIR]` and `ahc regen`: the harness side of C generation. It samples
the desired trajectory (harness.trajectory, with q1d = Omega(q2d) from the reference) and hands
the arrays to codegen.emit, which never imports the harness."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from codegen import spec as spec_mod
from codegen.emit import Desired, generate_all, generate_c
from codegen.emit.generate import MAX_TABLE_MB, desired_steps, renamed, resolve_output
from codegen.errors import SpecError
from codegen.model import Model, build
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory


def _checkout_generated() -> Path | None:
    """generated/ of the source checkout this package runs from; None in an installed package
    (there is no committed generated/ beside it then)."""
    root = Path(__file__).resolve().parents[2]
    return root / "generated" if (root / "pyproject.toml").is_file() else None


GENERATED = _checkout_generated()


def reference_of(model: Model) -> Reference:
    return Reference(model.robot, model.surfaces, model.part.dep, model.part.ind)


def sample_desired(model: Model, duration: float | None = None) -> Desired:
    """Desired samples at t_k = k / rate over [0, duration] (default trajectory.duration)."""
    sp = model.spec
    traj = Trajectory(sp, reference_of(model))
    T = sp["trajectory.duration"] if duration is None else duration
    N = desired_steps(T, sp["controller.rate"])
    rows = [traj.desired(k / sp["controller.rate"]) for k in range(N)]

    def stack(key):
        return np.array([r[key] for r in rows], dtype=float).reshape(N, -1)

    return Desired(q2d=stack("q2"), dq2d=stack("dq2"), ddq2d=stack("ddq2"), f_d=stack("force"),
                   q_d=stack("q"), dq_d=stack("dq"), ddq_d=stack("ddq"))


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
    path = generate_c(model, out, lambda: sample_desired(model), root=root,
                      max_table_mb=args.max_table_mb)
    print(f"wrote {path}")
    return 0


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
