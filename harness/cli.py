"""The `ahc` console command. It lives in the harness because some commands (simulate, verify,
bench) need the reference side; codegen never imports from here.

Errors a user can cause end as one line `ahc COMMAND: error: ...` and exit status 2: a
SpecError (bad spec, URDF, option, budget), and an OSError from the file system (a path
component that is a file, a name too long, a full disk) in any command."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from codegen.errors import SpecError

from . import numerics

numerics.before_numpy()

DESCRIPTION = ("ahc: adaptive hybrid position/force controllers (Jean & Fu) from a URDF and a "
               "contact task, as verified standalone C99.")

# command -> (module with add_arguments/command, one-line help)
COMMANDS = {
    "examples": ("harness.cli", "list the built-in specs"),
    "example": ("harness.cli", "print a built-in spec as TOML, to start your own from"),
    "model": ("harness.cli", "summarise the symbolic model of a spec"),
    "generate-c": ("harness.compiled.generate", "emit the standalone C controller of a spec"),
    "build": ("harness.compiled.build", "compile a generated directory (gcc, -Werror)"),
    "verify": ("harness.compiled.verify", "check compiled C against the Python reference"),
    "simulate": ("harness.sim.simulate", "closed-loop simulation with the reference plant"),
    "tune": ("harness.compiled.tune", "choose gains that keep the sampled closed loop stable"),
    "bench": ("harness.bench.run", "time the controllers against Pinocchio"),
    "regen": ("harness.compiled.generate", "regenerate generated/ for the built-in examples"),
    "demo": ("harness.demo", "the main job on panda-plane: generate, build, simulate"),
}


def _examples(args) -> int:
    from codegen import spec
    for name in spec.examples():
        first = spec.example_text(name).splitlines()[0].lstrip("# ")
        print(f"{name:<14} {first}")
    return 0


def _example(args) -> int:
    from codegen import spec
    sys.stdout.write(spec.example_text(args.name))
    return 0


def _model(args) -> int:
    from codegen import laws, model, spec
    from harness.compiled.generate import cached_check, sample_desired
    s = spec.load(args.spec).with_overrides(args.set)
    mdl = model.build(s)
    # printed once complete: a spec refused further down (its trajectory, say) gets its one-line
    # error and no half summary
    out = [model.summary(mdl)]
    costs, names = laws.constraint_costs(mdl), laws.CONSTRAINT_FORMS
    out.append("  constraint rates (operations): "
               + ", ".join(f"{names[k]} {v}" for k, v in costs.items())
               + f"; the step takes the {names[laws.constraint_form(mdl, costs)]}")
    law = laws.build_law(mdl)
    nnz = 0 if law.table_sparsity is None else law.table_sparsity.nnz()
    fl = laws.step_flops(law, nnz)
    out.append(f"  the step: {fl['total']} operations a sample ({fl['casadi']} in its CasADi "
               f"stages, {fl['update']} in the C update, {fl['table_products']} in the table "
               f"products)")
    # the design-time check generate-c applies (codegen.stability)
    desired = sample_desired(mdl)     # a trajectory it refuses refuses the spec
    try:
        out.append(f"  {cached_check(mdl, desired).line()}")
    except SpecError as e:        # the model is still worth printing: the check says where
        out.append(f"  sampled closed loop: not checked: {e}")
    print("\n".join(out))
    return 0


def add_arguments(name: str, p: argparse.ArgumentParser) -> None:
    if name == "example":
        p.add_argument("name", help="a name from `ahc examples`")
    elif name == "model":
        p.add_argument("spec", help="a spec file or a built-in example name")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override one spec field, e.g. controller.scheme=\"ne\"")


LOCAL = {"examples": _examples, "example": _example, "model": _model}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="ahc", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    mod = None
    for name, (modname, helptext) in COMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        if name != chosen:
            continue  # import only the module of the command that runs: startup stays fast
        if modname == "harness.cli":     # not __name__: that is __main__ under python -m
            add_arguments(name, p)
        else:
            mod = importlib.import_module(modname)
            (mod.add_regen_arguments if name == "regen" else mod.add_arguments)(p)
    args = parser.parse_args(argv)
    try:
        if mod is None:
            return LOCAL[args.command](args)
        return mod.regen_command(args) if args.command == "regen" else mod.command(args)
    except SpecError as e:
        print(f"ahc {args.command}: error: {_one_line(str(e))}", file=sys.stderr)
        return 2
    except OSError as e:
        if isinstance(e, BrokenPipeError):     # stdout closed (| head): no second error at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print(f"ahc {args.command}: error: {_os_error(e)}", file=sys.stderr)
        return 2


def _one_line(text: str) -> str:
    return " ".join(text.split()) if "\n" in text else text


def _os_error(e: OSError) -> str:
    """`strerror: path` (both paths for a rename), as the shell tools put it."""
    if e.strerror is None:
        return _one_line(str(e))
    names = [str(x) for x in (e.filename, e.filename2) if x is not None]
    return _one_line(f"{e.strerror}: {' -> '.join(names)}" if names else e.strerror)


if __name__ == "__main__":
    sys.exit(main())
