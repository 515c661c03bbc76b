"""One robot of `ahc bench`: its spec (a built-in example or a synthetic chain of
harness/bench/chains.py), the controller variants generated and built through the CLI as a user
runs them (wall and CPU seconds recorded; over a time limit: skipped and reported), and the
states every implementation is timed on.

A variant is a scheme, a configuration and a build profile:
- configuration `builtin`: the spec as shipped (controller.adaptation = "physical" and
  composite force learning gains.gamma_f > 0 for the built-in examples); `paper`: the paper's
  law, controller.adaptation = "gradient" and gains.gamma_f = 0;
- profile (build.profile): `portable` (C99 -O2) or `native` (-O3 -march=native
  -ffp-contract=fast, the Pinocchio peer's flags).
Implementation names: c-<scheme>[-paper][-native][-<tag>], e.g. c-ne (builtin, portable),
c-ne-paper-native.
"""
from __future__ import annotations

import compileall
import os
import re
import resource
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen import spec as spec_mod
from codegen.errors import SpecError
from codegen.model import Model
from codegen.model import build as build_model
from harness.compiled import build as cbuild
from harness.compiled.generate import reference_of
from harness.oracle.controllers import initial_theta, signals
from harness.oracle.trajectory import Trajectory

from . import chains
from .report import DESIRED_STORAGE

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = {"planar2": "planar2-line", "planar3": "planar3-line", "ur5": "ur5-plane",
            "panda": "panda-plane"}
BENCH_TABLE_MB = 1000.0
STATES_MAGIC = 0x42484341            # "AHCB", as in driver.c
CONFIGS = {"builtin": ("", ()),
           "paper": ("-paper", ('controller.adaptation="gradient"', "gains.gamma_f=0.0"))}
PROFILES = ("portable", "native")
# The timed states are unrelated random ones, not a motion: the envelope's history checks (q jump,
# stale sensor) are opened so that every state runs the whole step; the checks still run.
OPEN_ENVELOPE = ("limits.q_jump=1e6", "limits.stale_samples=100000", "limits.velocity_factor=1e6")
NE_LIMIT_FACTOR = 5      # ne's generation gets a longer limit: its growth with n is a target


def impl_name(scheme: str, config: str = "builtin", profile: str = "portable",
              tag: str = "") -> str:
    return (f"c-{scheme}{CONFIGS[config][0]}{'-native' if profile == 'native' else ''}"
            f"{'-' + tag if tag else ''}")


def _log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


@dataclass
class Case:
    robot: str               # planar2 ... or chainN
    spec_arg: str            # what the CLI gets: an example name or a spec file
    spec: spec_mod.Spec
    model: Model
    sets: tuple = ()         # overrides applied to spec_arg (in-process and on the CLI)
    built: dict = field(default_factory=dict)   # impl -> Controller


@dataclass
class Controller:
    impl: str
    scheme: str
    config: str
    profile: str
    name: str
    directory: Path
    driver: Path              # the timing driver, built with the controller's flags
    counter: Path | None      # the same for callgrind (native: without AVX-512), or None
    manifest: dict
    generation: dict          # the generation record

    @property
    def flags(self) -> str:
        return " ".join(cbuild.flags_of(self.profile))


def check_robot(robot: str) -> None:
    """SpecError unless `robot` names a built-in example or chain<n>."""
    if robot not in EXAMPLES and not re.fullmatch(r"chain[1-9][0-9]*", robot):
        raise SpecError(f"--robots: {robot!r} is not one of {', '.join(EXAMPLES)} or chain<n>")


def load_case(robot: str, work: Path) -> Case:
    """The spec of a robot name: a built-in example, or chain<n> written into work/specs."""
    check_robot(robot)
    if robot in EXAMPLES:
        arg = EXAMPLES[robot]
    else:
        arg = str(chains.write_chain(work / "specs", int(robot[5:]), seed=0))
    sp = spec_mod.load(arg)
    sets = _frequency_sets(sp, robot) + OPEN_ENVELOPE
    sp = sp.with_overrides(list(sets))
    return Case(robot, arg, sp, build_model(sp), sets)


def _frequency_sets(sp: spec_mod.Spec, robot: str) -> tuple[str, ...]:
    """harness.trajectory's default band widens with m (f sqrt(p_m): 3 Hz at m = 31); a chain
    with m > 16 gets a bounded one instead: distinct values in [0.2, 0.5] Hz (golden-ratio
    spacing), so its states stay near the nominal configuration."""
    if not robot.startswith("chain") or sp["trajectory.frequency"] is not None:
        return ()
    m = int(robot[5:]) - 1          # one plane: r = 1
    if m <= 16:
        return ()
    freqs = [round(0.2 + 0.3 * ((k * 0.6180339887498949) % 1.0), 6) for k in range(1, m + 1)]
    return (f"trajectory.frequency=[{', '.join(map(repr, freqs))}]",)


# --- generation and build through the CLI ------------------------------------------------------

def _child_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def compile_sources() -> None:
    """The package's bytecode, as pip writes it at install time, so that no timed child
    compiles Python (under PYTHONDONTWRITEBYTECODE, as on the bench machine, each generate-c
    would spend 0.1 s doing it)."""
    for pkg in ("codegen", "harness", "templates"):
        compileall.compile_dir(ROOT / pkg, quiet=1)


def timed_run(cmd: list[str], cwd: Path, timeout: float, **env_extra: str) -> dict:
    """Run a child; {ok, wall_s, cpu_s (user + sys of the child: its cost on one core), error}."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               **env_extra)
    cpu0, t0 = _child_cpu(), time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=timeout)
        ok, err = proc.returncode == 0, proc.stderr.strip()[-600:]
    except subprocess.TimeoutExpired:
        ok, err = False, f"time limit of {timeout:.0f} s exceeded"
    return {"ok": ok, "wall_s": time.perf_counter() - t0, "cpu_s": _child_cpu() - cpu0,
            "error": None if ok else err}


def _source_bytes(directory: Path) -> int:
    return sum(p.stat().st_size for p in directory.iterdir()
               if p.suffix in (".c", ".h") and p.is_file())


def _text_bytes(build_dir: Path, name: str) -> int | None:
    """Machine code (.text) of the controller's objects (`size -A`: code only, not the
    trajectory and table arrays)."""
    objs = [build_dir / f"{stem}.o" for stem in (name, f"{name}_casadi", f"{name}_traj")]
    if shutil.which("size") is None or not all(o.is_file() for o in objs):
        return None
    total = 0
    for o in objs:
        out = subprocess.run(["size", "-A", str(o)], capture_output=True, text=True)
        total += sum(int(parts[1]) for parts in (line.split() for line in out.stdout.splitlines())
                     if len(parts) == 3 and parts[0].startswith(".text") and parts[1].isdigit())
    return total


def step_function(man: dict) -> dict:
    return next(f for f in man["functions"] if f["role"] == "step")


def generate_and_build(case: Case, scheme: str, work: Path, settings, config: str = "builtin",
                       profile: str = "portable", sets: tuple[str, ...] = (),
                       tag: str = "") -> Controller | dict:
    """generate-c and build one variant through the CLI; the timing driver compiled against
    it (and, with settings.count, the callgrind one). Returns the Controller, or the generation
    record of a failure / skip."""
    from .driver import compile_driver, counting_build
    impl = impl_name(scheme, config, profile, tag)
    suffix = impl[2:].replace("-", "_")
    name = f"{case.spec.name}_{suffix}"
    rel = Path("gen") / name
    shutil.rmtree(work / rel, ignore_errors=True)
    sets = [*case.sets, f'controller.scheme="{scheme}"', *CONFIGS[config][1],
            f'build.profile="{profile}"', *sets]
    if scheme == "le-desired":
        sets = [f"trajectory.duration={settings.desired_duration!r}",
                *([f'table.storage="{DESIRED_STORAGE}"'] if not tag else []), *sets]
    rec = {"kind": "generation", "robot": case.robot, "n": case.model.n, "scheme": scheme,
           "config": config, "profile": profile, "impl": impl, "name": name, "sets": sets}
    cli = [sys.executable, "-m", "harness.cli"]
    limit = settings.gen_timeout * (NE_LIMIT_FACTOR if scheme == "ne" else 1)
    rec["time_limit_s"] = limit
    # the long chains' le-desired tables (tens of MB) are above generate-c's default budget;
    # the step is timed on fixed states, never in a loop, so the design-time check's refusal
    # (the paper's law on panda le-desired: 1.0004) does not apply
    # cold: a cache of its own, empty, so that the design-time check runs as for a new spec
    # (an earlier bench leaves the same specs checked in the user's cache)
    cache = work / "cache" / name
    shutil.rmtree(cache, ignore_errors=True)
    gen = timed_run([*cli, "generate-c", case.spec_arg, "-o", str(rel), "--name", name,
                     "--max-table-mb", str(BENCH_TABLE_MB), "--allow-unstable",
                     *[a for s in sets for a in ("--set", s)]], work, limit,
                    AHC_CACHE=str(cache.resolve()))
    rec.update(generate_wall_s=gen["wall_s"], generate_cpu_s=gen["cpu_s"])
    if not gen["ok"]:
        rec.update(ok=False, skipped=f"generate-c: {gen['error']}")
        return rec
    directory = work / rel
    b = timed_run([*cli, "build", str(directory)], work, limit)
    rec.update(build_wall_s=b["wall_s"], build_cpu_s=b["cpu_s"])
    if not b["ok"]:
        rec.update(ok=False, skipped=f"build: {b['error']}")
        return rec
    man = cbuild.read_manifest(directory)
    step = step_function(man)
    rec.update(ok=True, skipped=None, source_bytes=_source_bytes(directory),
               text_bytes=_text_bytes(directory / "build", name),
               step_flops=man["step_flops"]["total"], step_flops_parts=man["step_flops"],
               step_instructions=step["instructions"],
               ram_bytes=man["bytes"]["state"], work_bytes=man["bytes"]["work"],
               rom_table_bytes=man["bytes"]["table"],
               rom_trajectory_bytes=man["bytes"]["trajectory"], table=man["table"])
    if scheme == "le-desired":
        tb, tab = man["bytes"]["table"], man["table"]
        per = tb / max(tab["samples"], 1)
        full = int(round(case.spec["trajectory.duration"] * man["rate"]))
        rec.update(table_bytes_per_sample=per,
                   table_bytes_full_trajectory=per * (full // tab["decimation"] + 1),
                   full_trajectory_s=case.spec["trajectory.duration"])
    flags = tuple(cbuild.flags_of(profile))
    driver = compile_driver(name, directory, directory / "build", flags)
    counter = counting_build(name, directory, profile) if settings.count else None
    return Controller(impl, scheme, config, profile, name, directory, driver, counter, man, rec)


# --- states -----------------------------------------------------------------------------------

def walk_times(case: Case, count: int, duration: float) -> np.ndarray:
    """The times of `count` states for a walk of an embedded table of `duration` s: the driver
    passes ref = NULL, so call i reads the table's sample i (from 0 again where the table
    ends, where the driver re-initialises), and state i belongs at t = i / rate."""
    rate = float(case.spec["controller.rate"])
    return (np.arange(count) % spec_mod.desired_steps(duration, rate)) / rate


def make_states(case: Case, count: int, seed: int = 0,
                times: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """`count` states near the desired trajectory, on the constraint.

    t (N,) uniform over the trajectory, sorted (or `times`: walk_times); q2 = q2d(t) + N(0,
    0.01 rad), dq2 = dq2d(t) + N(0, 0.05 rad/s); q, dq = Reference.complete (q1 = Omega(q2),
    dq = X dq2); force = f_d(t) + N(0, 0.5 N); ref (N, 3m + r) = [q2d, dq2d, ddq2d, f_d] at t.
    For the peers also dqr, ddqr (N, n) (THEORY 4, from harness.controllers.signals) and theta
    (N, p) = theta^0 (p,)."""
    model, sp = case.model, case.spec
    ref = reference_of(model)
    traj = Trajectory(sp, ref)
    rng = np.random.default_rng([seed, model.n])
    T = float(sp["trajectory.duration"])
    out = {k: [] for k in ("t", "q", "dq", "force", "ref", "dqr", "ddqr")}
    for t in np.sort(rng.uniform(0.0, T, count)) if times is None else times:
        d = traj.desired(float(t))
        q2 = d["q2"] + rng.normal(0.0, 0.01, model.m)
        dq2 = d["dq2"] + rng.normal(0.0, 0.05, model.m)
        q, dq, _ = ref.complete(q2, dq2, None, d["q"][ref.dep])
        f = np.atleast_1d(d["force"]) + rng.normal(0.0, 0.5, model.r)
        sig = signals(ref, traj, sp["gains.k_r"], float(t), q, dq)
        for k, v in (("t", t), ("q", q), ("dq", dq), ("force", f), ("dqr", sig.dqr),
                     ("ddqr", sig.ddqr),
                     ("ref", np.concatenate([d["q2"], d["dq2"], d["ddq2"],
                                             np.atleast_1d(d["force"])]))):
            out[k].append(np.atleast_1d(np.asarray(v, float)))
    states = {k: np.array(v) for k, v in out.items()}
    states["t"] = states["t"].reshape(-1)
    states["theta"] = np.tile(initial_theta(sp, ref), (count, 1))
    return states


def write_states(path: Path, states: dict, walk: bool) -> None:
    """The driver's states file (see driver.c)."""
    N, nq = states["q"].shape
    nc, nref = states["force"].shape[1], states["ref"].shape[1]
    with open(path, "wb") as f:
        np.array([STATES_MAGIC, N, nq, nc, nref, int(walk), 0, 0], dtype=np.int64).tofile(f)
        for k in ("q", "dq", "force", "ref"):
            np.ascontiguousarray(states[k], dtype=np.float64).tofile(f)
