"""`ahc demo` (`make demo`): the main job on a built-in example. Generate the C controller of
panda-plane, build it, run it in closed loop with the reference plant (sampled sensor), print the
summary and write the plots."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from codegen import spec as spec_mod
from codegen.emit import generate_c
from codegen.model import build as build_model
from harness.compiled.build import build
from harness.compiled.generate import sample_desired
from harness.sim.plots import plot
from harness.sim.simulate import after_run, run, summary_table, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--example", default="panda-plane", help="built-in spec (default panda-plane)")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5)")


def command(args) -> int:
    out = Path(args.out)
    spec = spec_mod.load(args.example).with_overrides(
        [f"trajectory.duration={args.duration!r}", 'sim.sensor="sampled"'])
    t0 = time.perf_counter()
    model = build_model(spec)
    desired = sample_desired(model) if spec["controller.scheme"] == "le-desired" else None
    directory = generate_c(model, out / spec.name, desired)
    t1 = time.perf_counter()
    built = build(directory)
    t2 = time.perf_counter()
    print(f"generated {directory} in {t1 - t0:.2f} s, built {built.shared.name} in "
          f"{t2 - t1:.2f} s")
    res = run(spec, controller="c", c_dir=directory)
    print(summary_table(res))
    png, js = out / f"{spec.name}.png", out / f"{spec.name}.json"
    plot(res, png)
    write_json(res, js)
    print(f"wrote {png} and {js}")
    for line in after_run(res.summary):
        print(f"ahc demo: {line}", file=sys.stderr)
    return 1 if res.summary["diverged"] else 0
