"""`ahc bench`: the compiled controllers timed against their peers, in one run (issue 5).

For each robot (built-in examples and the synthetic chains of harness/chains.py) and scheme:
1. generate-c and build through the CLI, as a user would (subprocesses with a time limit; wall and
   CPU seconds recorded; a generation over the limit is skipped and reported);
2. pre-generate random states near the desired trajectory, ON the constraint
   (Reference.complete), so every step must return 0 (checked and counted);
3. time, alternating the implementations round by round on the same states:
   - c-<scheme>: harness/bench/driver.c compiled with the controller (one NAME_step a call),
   - c-ne-ctypes: NAME_step called from Python through ctypes (pointers prepared beforehand),
   - python-<scheme>: the reference controller's step (harness.controllers),
   - pinocchio-*: the C++ peer (harness/peer_build.py: rnea, computeJointTorqueRegressor, the
     le-online route) on the same (q, dq, dqr, ddqr, theta^);
4. derive the targets of issue 5 as ratios, growth exponents on the chains, the le-desired table
   storage options for Panda (memory over 10 s at 1 kHz; step time; effect on tracking in a
   short sampled simulation with the compiled controller), and the memory-bandwidth bound.

Output: JSON (a list of records, each with a "kind": machine, timing, generation, check,
storage, bandwidth, target, growth), plots, and the generated part of docs/benchmarks.md.
Timings are never asserted anywhere; the machines are noisy (see docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from codegen import spec as spec_mod
from codegen.errors import SpecError
from codegen.model import Model
from codegen.model import build as build_model
from harness.compiled import build as cbuild
from harness.compiled.generate import reference_of
from harness.oracle.controllers import initial_theta, make_controller, signals
from harness.oracle.trajectory import Trajectory

from . import chains, peer_build
from .report import DESIRED_STORAGE, markdown_tables, plot, rederive, write_markdown

ROOT = Path(__file__).resolve().parents[2]
DRIVER = Path(__file__).with_name("driver.c")
EXAMPLES = {"planar2": "planar2-line", "planar3": "planar3-line", "ur5": "ur5-plane",
            "panda": "panda-plane"}
CHAINS = (2, 4, 8, 12, 16, 24, 32)
BENCH_TABLE_MB = 1000.0
SCHEMES = ("ne", "le-online", "le-desired")
STATES_MAGIC = 0x42484341            # "AHCB", as in driver.c
DRIVER_FLAGS = cbuild.CFLAGS         # the driver and the library: the `ahc build` flags
# The timed states are unrelated random ones, not a motion: the envelope's history checks (q jump,
# stale sensor) are opened so that every state runs the whole step; the checks still run.
OPEN_ENVELOPE = ("limits.q_jump=1e6", "limits.stale_samples=100000", "limits.velocity_factor=1e6")
STORAGE_OPTIONS = (("dense", 1), ("sparse", 1), ("float32", 1), ("sparse", 10), ("float32", 10))


@dataclass(frozen=True)
class Settings:
    repeats: int            # timed blocks per implementation and round
    rounds: int             # alternation rounds (implementations rotate their order)
    target_ms: float        # length of one timed block
    states: int             # pre-generated states a robot
    python_calls: int       # calls in one timed block of a Python controller
    gen_timeout: float      # s, limit for one generate-c (and for one build)
    desired_duration: float  # s of trajectory embedded in the timed le-desired table
    ne_only_above: int      # chains with more joints time ne only
    storage: bool           # the le-desired storage study (Panda)
    sim_duration: float     # s, the tracking simulations of the storage study
    variants: bool = True   # Panda also at -O3 -march=native and with shared estimates


FULL = Settings(repeats=3, rounds=3, target_ms=10.0, states=500, python_calls=30,
                gen_timeout=60.0, desired_duration=1.0, ne_only_above=10 ** 6, storage=True,
                sim_duration=1.0)
QUICK = Settings(repeats=3, rounds=2, target_ms=5.0, states=256, python_calls=10,
                 gen_timeout=60.0, desired_duration=0.3, ne_only_above=8, storage=False,
                 sim_duration=0.5, variants=False)
QUICK_ROBOTS = ("planar2", "panda", "chain2", "chain8", "chain16", "chain32")
FULL_ROBOTS = tuple(EXAMPLES) + tuple(f"chain{n}" for n in CHAINS)


def _log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


# --- one robot: spec, generation, build -------------------------------------------------------

@dataclass
class Case:
    robot: str               # planar2 ... or chainN
    spec_arg: str            # what the CLI gets: an example name or a spec file
    spec: spec_mod.Spec
    model: Model
    sets: tuple = ()         # overrides applied to spec_arg (in-process and on the CLI)
    built: dict = field(default_factory=dict)   # scheme -> Controller


@dataclass
class Controller:
    scheme: str
    name: str
    directory: Path
    driver: Path
    manifest: dict
    generation: dict          # the generation record


def load_case(robot: str, work: Path) -> Case:
    """The spec of a robot name: a built-in example, or chain<n> written into work/specs."""
    if robot in EXAMPLES:
        arg = EXAMPLES[robot]
    elif re.fullmatch(r"chain[1-9][0-9]*", robot):
        arg = str(chains.write_chain(work / "specs", int(robot[5:]), seed=0))
    else:
        raise SpecError(f"--robots: {robot!r} is not one of {', '.join(EXAMPLES)} or chain<n>")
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


def _child_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _timed_run(cmd: list[str], cwd: Path, timeout: float) -> dict:
    """Run a child; {ok, wall_s, cpu_s (user + sys of the child: its cost on one core), error}."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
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
    """Machine code (.text) of the controller's three objects (`size`, Berkeley format)."""
    objs = [str(build_dir / f"{stem}.o") for stem in (name, f"{name}_casadi", f"{name}_traj")]
    if shutil.which("size") is None or not all(Path(o).is_file() for o in objs):
        return None
    out = subprocess.run(["size", *objs], capture_output=True, text=True)
    rows = [line.split() for line in out.stdout.splitlines()[1:] if line.strip()]
    return sum(int(r[0]) for r in rows) if out.returncode == 0 else None


def _step_function(man: dict) -> dict:
    return next(f for f in man["functions"] if f["role"] == "step")


def generate_and_build(case: Case, scheme: str, work: Path, st: Settings,
                       sets: tuple[str, ...] = (), tag: str = "") -> Controller | dict:
    """generate-c and build one controller through the CLI; the driver compiled against it.
    Returns the Controller, or the generation record of a failure / skip."""
    suffix = scheme.replace("-", "_") + (f"_{tag}" if tag else "")
    name = f"{case.spec.name}_{suffix}"
    rel = Path("gen") / name
    shutil.rmtree(work / rel, ignore_errors=True)
    sets = [*case.sets, f'controller.scheme="{scheme}"', *sets]
    if scheme == "le-desired":
        sets = [f"trajectory.duration={st.desired_duration!r}",
                *([f'table.storage="{DESIRED_STORAGE}"'] if not tag else []), *sets]
    rec = {"kind": "generation", "robot": case.robot, "n": case.model.n, "scheme": scheme,
           "name": name, "sets": sets}
    cli = [sys.executable, "-m", "harness.cli"]
    # ne gets a longer limit: its growth with n is a target, and its generated file also carries
    # the exported role functions (the n x 10n regressor among them), large for long chains
    limit = st.gen_timeout * (NE_LIMIT_FACTOR if scheme == "ne" else 1)
    rec["time_limit_s"] = limit
    # the long chains' le-desired tables (tens of MB) are what the storage study measures:
    # above generate-c's default table budget
    gen = _timed_run([*cli, "generate-c", case.spec_arg, "-o", str(rel), "--name", name,
                      "--max-table-mb", str(BENCH_TABLE_MB),
                      *[a for s in sets for a in ("--set", s)]], work, limit)
    rec.update(generate_wall_s=gen["wall_s"], generate_cpu_s=gen["cpu_s"])
    if not gen["ok"]:
        rec.update(ok=False, skipped=f"generate-c: {gen['error']}")
        return rec
    directory = work / rel
    b = _timed_run([*cli, "build", str(directory)], work, limit)
    rec.update(build_wall_s=b["wall_s"], build_cpu_s=b["cpu_s"])
    if not b["ok"]:
        rec.update(ok=False, skipped=f"build: {b['error']}")
        return rec
    man = cbuild.read_manifest(directory)
    step = _step_function(man)
    rec.update(ok=True, skipped=None, source_bytes=_source_bytes(directory),
               text_bytes=_text_bytes(directory / "build", name),
               step_flops=step["flops"], step_instructions=step["instructions"],
               ram_bytes=man["bytes"]["state"], work_bytes=man["bytes"]["work"],
               rom_table_bytes=man["bytes"]["table"],
               rom_trajectory_bytes=man["bytes"]["trajectory"], table=man["table"])
    if scheme == "le-desired":
        tb, tab = man["bytes"]["table"], man["table"]
        per = tb / max(tab["samples"], 1)
        full = 1 + int(round(case.spec["trajectory.duration"] * man["rate"])) - 1
        rec.update(table_bytes_per_sample=per,
                   table_bytes_full_trajectory=per * (full // tab["decimation"] + 1),
                   full_trajectory_s=case.spec["trajectory.duration"])
    driver = _compile_driver(name, directory, directory / "build", DRIVER_FLAGS)
    return Controller(scheme, name, directory, driver, man, rec)


# --- states -----------------------------------------------------------------------------------

def make_states(case: Case, count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """`count` states near the desired trajectory, on the constraint.

    t (N,) uniform over the trajectory; q2 = q2d(t) + N(0, 0.01 rad), dq2 = dq2d(t) +
    N(0, 0.05 rad/s); q, dq = Reference.complete (q1 = Omega(q2), dq = X dq2); force = f_d(t) +
    N(0, 0.5 N); ref (N, 3m + r) = [q2d, dq2d, ddq2d, f_d] at t. For the peers also dqr, ddqr
    (N, n) (THEORY 4, from harness.controllers.signals) and theta (N, p) = theta^0 (p,)."""
    model, sp = case.model, case.spec
    ref = reference_of(model)
    traj = Trajectory(sp, ref)
    rng = np.random.default_rng([seed, model.n])
    T = float(sp["trajectory.duration"])
    out = {k: [] for k in ("t", "q", "dq", "force", "ref", "dqr", "ddqr")}
    for t in np.sort(rng.uniform(0.0, T, count)):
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


def _driver(ctrl: Controller, args: list[str]) -> dict:
    proc = subprocess.run([str(ctrl.driver), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{ctrl.driver} {' '.join(args)}: {proc.stderr.strip()}")
    return json.loads(proc.stdout)


def check_states(ctrl: Controller, states_file: Path) -> dict:
    """Every state through NAME_step once: {steps, nonzero, statuses, checksum}."""
    return _driver(ctrl, ["check", str(states_file)])


# --- the timed implementations -----------------------------------------------------------------

class Timer:
    """Accumulates timed blocks (ns a call) of one implementation over the rounds."""

    def __init__(self, robot: str, n: int, impl: str, **extra):
        self.robot, self.n, self.impl, self.extra = robot, n, impl, extra
        self.blocks: list[float] = []
        self.nonzero = 0

    def record(self) -> dict:
        b = np.array(self.blocks)
        return {"kind": "timing", "robot": self.robot, "n": self.n, "impl": self.impl,
                "ns_per_call_median": float(np.median(b)), "ns_per_call_min": float(b.min()),
                "ns_per_call_max": float(b.max()), "repeats": int(b.size),
                "nonzero_status": self.nonzero, **self.extra}


def _c_job(ctrl: Controller, states_file: Path, st: Settings, timer: Timer):
    def run():
        out = _driver(ctrl, ["time", str(states_file), str(st.repeats), repr(st.target_ms)])
        timer.blocks += out["blocks"]
        timer.nonzero += out["nonzero"]
        timer.extra.update(calls_per_repeat=out["calls_per_repeat"], states=out["states"])
    return run


def _ctypes_job(ctrl: Controller, states: dict, st: Settings, timer: Timer):
    """NAME_step through ctypes with every pointer prepared: the cost of the call itself."""
    from harness.compiled.cload import CLibrary
    lib = CLibrary(ctrl.directory)
    cc = lib.controller()
    step, init, state = lib.api["step"], lib.api["init"], cc._state
    arrs = {k: np.ascontiguousarray(states[k]) for k in ("q", "dq", "force", "ref")}
    ptrs = [[a[i].ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for k, a in arrs.items()]
            for i in range(len(states["q"]))]
    tau = np.zeros(lib.nq)
    tp = tau.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    calls = max(len(ptrs), 2000)

    def run():
        for q, dq, f, r in ptrs[:200]:              # warm-up
            step(state, q, dq, f, r, tp)
        for _ in range(st.repeats):
            bad = 0
            t0 = time.perf_counter_ns()
            for k in range(calls):
                i = k % len(ptrs)
                if i == 0:
                    init(state, None)
                q, dq, f, r = ptrs[i]
                bad += step(state, q, dq, f, r, tp) != 0
            timer.blocks.append((time.perf_counter_ns() - t0) / calls)
            timer.nonzero += bad
        timer.extra.update(calls_per_repeat=calls, states=len(ptrs))
    return run


def _python_job(case: Case, scheme: str, states: dict, st: Settings, timer: Timer):
    sp = case.spec.with_overrides([f'controller.scheme="{scheme}"'])
    ref = reference_of(case.model)
    traj = Trajectory(sp, ref)
    ctrl = make_controller(sp, ref, traj)
    theta0 = ctrl.theta.copy()
    N = len(states["t"])

    def run():
        ctrl.step(float(states["t"][0]), states["q"][0], states["dq"][0], states["force"][0])
        for _ in range(st.repeats):
            t0 = time.perf_counter_ns()
            for k in range(st.python_calls):
                i = k % N
                if i == 0:
                    ctrl.theta = theta0.copy()
                ctrl.step(float(states["t"][i]), states["q"][i], states["dq"][i],
                          states["force"][i])
            timer.blocks.append((time.perf_counter_ns() - t0) / st.python_calls)
        timer.extra.update(calls_per_repeat=st.python_calls, states=min(N, st.python_calls))
    return run


def _peer_job(case: Case, binary: Path, states: dict, st: Settings, timers: dict):
    rob = case.model.robot
    pstates = {"q": states["q"], "dq": states["dq"], "dqr": states["dqr"],
               "ddqr": states["ddqr"], "theta": states["theta"][:, :case.model.p]}

    def run():
        for rec in peer_build.run_peer(binary, rob.urdf, case.spec["robot.locked_joints"],
                                       pstates, repeats=st.repeats, target_ms=st.target_ms):
            t = timers.setdefault(rec["impl"], Timer(case.robot, case.model.n, rec["impl"]))
            # the peer reports median/min/max of its blocks; keep the median of each run as a
            # block, and the extremes
            t.blocks.append(rec["ns_per_call_median"])
            t.extra.update(build=rec["build"], flags=rec["flags"],
                           calls_per_repeat=rec["calls_per_repeat"], states=rec["states"])
            t.extra["peer_min"] = min(t.extra.get("peer_min", np.inf), rec["ns_per_call_min"])
            t.extra["peer_max"] = max(t.extra.get("peer_max", 0.0), rec["ns_per_call_max"])
    return run


NE_LIMIT_FACTOR = 5
NATIVE_FLAGS = ("-O3", "-march=native")     # appended: the peer's optimisation flags
VARIANT_ROBOTS = ("panda",)


def _compile_driver(name: str, directory: Path, build_dir: Path, flags: tuple) -> Path:
    driver = build_dir / "bench_driver"
    proc = subprocess.run(["gcc", *flags, f"-DAHC_NAME={name}", "-I", str(directory),
                           str(DRIVER), str(build_dir / f"lib{name}.a"), "-lm", "-o",
                           str(driver)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the timing driver for {name} failed:\n{proc.stderr}")
    return driver


def native_variant(ctrl: Controller) -> Controller:
    """The same generated controller built with the peer's -O3 -march=native (not the
    `ahc build` default; shows what the compiler flags are worth)."""
    bdir = ctrl.directory / "build-native"
    cbuild.build(ctrl.directory, bdir, extra=NATIVE_FLAGS)
    driver = _compile_driver(ctrl.name, ctrl.directory, bdir, (*DRIVER_FLAGS, *NATIVE_FLAGS))
    return replace(ctrl, driver=driver)


def variant_jobs(case: Case, work: Path, st: Settings, files: dict, timers: dict,
                 records: list) -> list:
    """Extra timed implementations that show what would close a missed target: every built
    scheme at -O3 -march=native (c-<scheme>-native), and ne / le-online with one shared
    estimate instead of the paper's split theta1, theta2 (c-<scheme>-shared: half the
    regressor products, one NE recursion instead of two)."""
    jobs, n = [], case.model.n
    for scheme, ctrl in list(case.built.items()):
        _log(f"{case.robot}: variant {scheme} -O3 -march=native")
        v = native_variant(ctrl)
        t = timers[f"c-{scheme}-native"] = Timer(case.robot, n, f"c-{scheme}-native",
                                                 flags=" ".join((*DRIVER_FLAGS, *NATIVE_FLAGS)),
                                                 flops=_step_function(v.manifest)["flops"])
        jobs.append(_c_job(v, files[scheme == "le-desired"], st, t))
    for scheme in ("ne", "le-online"):
        if scheme not in case.built:
            continue
        _log(f"{case.robot}: variant {scheme} shared estimates")
        got = generate_and_build(case, scheme, work, st, ('controller.estimates="shared"',),
                                 tag="shared")
        if isinstance(got, dict):
            records.append(got)
            continue
        records.append({**got.generation, "scheme": f"{scheme} (shared)"})
        t = timers[f"c-{scheme}-shared"] = Timer(case.robot, n, f"c-{scheme}-shared",
                                                 flags=" ".join(DRIVER_FLAGS),
                                                 flops=_step_function(got.manifest)["flops"])
        jobs.append(_c_job(got, files[False], st, t))
    return jobs


def time_case(case: Case, work: Path, st: Settings, peer: Path | None,
              schemes: tuple[str, ...]) -> list[dict]:
    """Generate, build, check and time every implementation of one robot."""
    records, jobs, timers = [], [], {}
    n = case.model.n
    states = make_states(case, st.states)
    sdir = work / "states"
    sdir.mkdir(parents=True, exist_ok=True)
    files = {walk: sdir / f"{case.robot}{'-walk' if walk else ''}.bin" for walk in (False, True)}
    for walk, path in files.items():
        write_states(path, states, walk)
    for scheme in schemes:
        if scheme != "ne" and n > st.ne_only_above:
            records.append({"kind": "generation", "robot": case.robot, "n": n, "scheme": scheme,
                            "ok": False, "skipped": f"--quick: ne only above n = "
                                                    f"{st.ne_only_above}"})
            continue
        _log(f"{case.robot}: generate-c + build {scheme}")
        got = generate_and_build(case, scheme, work, st)
        if isinstance(got, dict):
            _log(f"{case.robot} {scheme}: skipped ({got['skipped'][:120]})")
            records.append(got)
            continue
        case.built[scheme] = got
        records.append(got.generation)
        chk = check_states(got, files[scheme == "le-desired"])
        records.append({"kind": "check", "robot": case.robot, "n": n, "impl": f"c-{scheme}",
                        **chk})
        step = _step_function(got.manifest)
        t = timers[f"c-{scheme}"] = Timer(case.robot, n, f"c-{scheme}", flops=step["flops"],
                                           flags=" ".join(DRIVER_FLAGS),
                                           ram_bytes=got.manifest["bytes"]["state"],
                                           rom_table_bytes=got.manifest["bytes"]["table"])
        jobs.append(_c_job(got, files[scheme == "le-desired"], st, t))
        if scheme == "ne":
            tc = timers["c-ne-ctypes"] = Timer(case.robot, n, "c-ne-ctypes")
            jobs.append(_ctypes_job(got, states, st, tc))
        tp = timers[f"python-{scheme}"] = Timer(case.robot, n, f"python-{scheme}")
        jobs.append(_python_job(case, scheme, states, st, tp))
    if st.variants and case.robot in VARIANT_ROBOTS:
        jobs += variant_jobs(case, work, st, files, timers, records)
    if peer is not None:
        jobs.append(_peer_job(case, peer, states, st, timers))
    _log(f"{case.robot}: timing {len(jobs)} jobs x {st.rounds} rounds")
    for r in range(st.rounds):
        for k in range(len(jobs)):
            jobs[(k + r) % len(jobs)]()     # rotate the order: slow drifts spread out
    for t in timers.values():
        rec = t.record()
        if "flops" in rec:
            rec["flops_per_s"] = rec["flops"] / rec["ns_per_call_median"] * 1e9
        records.append(rec)
    return records


# --- machine, bandwidth, storage study -----------------------------------------------------------

def machine_record(peer: Path | None) -> dict:
    cpu = "unknown"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in
                   Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout \
        if shutil.which("lscpu") else ""
    caches = {m.group(1): m.group(2).strip()
              for m in re.finditer(r"^(L\w+) cache:\s*(.+)$", lscpu, re.M)}
    import casadi
    import pinocchio
    rec = {"kind": "machine", "cpu": cpu, "cores": os.cpu_count(), "caches": caches,
           "compiler": cc.splitlines()[0] if cc else "unknown",
           "c_flags": " ".join(DRIVER_FLAGS), "python": platform.python_version(),
           "numpy": np.__version__, "casadi": casadi.__version__,
           "pinocchio": pinocchio.__version__, "platform": platform.platform(),
           "loadavg_start": os.getloadavg()[0]}
    if peer is not None:
        rec["peer"] = peer_build.peer_info(peer)
    return rec


def bandwidth_record(ctrl: Controller, mbytes: int = 512, repeats: int = 5) -> dict:
    """Stream-read and memcpy bandwidth measured by the driver, over a buffer far beyond L2."""
    out = _driver(ctrl, ["bandwidth", str(mbytes), str(repeats)])
    return {"kind": "bandwidth", **out}


# The sampled le-desired Panda run diverged within 30 ms at the earlier spec gains K_p = 100,
# K_v = 20 (Python and C controller alike: dt eig(Mbar^-1 K_v) > 2, not the table); the
# tracking comparison of the storage options pins these gains so it does not depend on the spec.
SIM_GAINS = ("gains.K_p=20.0", "gains.K_v=5.0")


def walk_torques(ctrl: Controller, states: dict) -> np.ndarray:
    """(N, n) torques of NAME_step along the embedded table (ref = NULL) from theta0, fed with
    the given states in order (re-initialised where the table ends): the open-loop effect of a
    table option on the control signal."""
    from harness.compiled.cload import CLibrary
    cc = CLibrary(ctrl.directory).controller()
    steps = ctrl.manifest["table"]["steps"]
    out = []
    for i, (q, dq, f) in enumerate(zip(states["q"], states["dq"], states["force"])):
        if i % steps == 0:
            cc.init()
        status, tau = cc.step_raw(q, dq, f, None)
        if status != 0:
            raise RuntimeError(f"{ctrl.name}: status {status} on a valid state")
        out.append(tau)
    return np.array(out)


def storage_study(case: Case, work: Path, st: Settings, bw: dict | None) -> list[dict]:
    """The le-desired table options for Panda: memory over the spec's 10 s at 1 kHz (built by
    codegen.emit.table, no C), the step time of the compiled controller (a short table), the
    bandwidth bound, and tracking in a sampled simulation with the compiled controller."""
    from codegen.emit.table import build_table
    from codegen.laws import build_law
    from harness.compiled.generate import sample_desired
    from harness.sim.simulate import run as simulate_run
    base = case.spec.with_overrides(['controller.scheme="le-desired"'])
    full = sample_desired(build_model(base))             # trajectory.duration at the rate
    states = make_states(case, st.states, seed=5)
    records, taus = [], {}
    for storage, k in STORAGE_OPTIONS:
        sets = [f'table.storage="{storage}"', f"table.decimation={k}"]
        sp = base.with_overrides(sets)
        mdl = build_model(sp)
        tab = build_table(build_law(mdl), full)
        rec = {"kind": "storage", "robot": case.robot, "n": mdl.n, "storage": storage,
               "decimation": k, "duration_s": float(sp["trajectory.duration"]),
               "rate": float(sp["controller.rate"]), "samples": tab.samples,
               "table_bytes": tab.table_bytes,
               "bytes_per_control_step": tab.table_bytes / tab.steps,
               "bytes_per_stored_sample": tab.table_bytes / tab.samples,
               "lossless": storage != "float32" and k == 1}
        if bw is not None:
            # decimated: consecutive steps share their two stored samples, so a step streams
            # bytes_per_control_step on average
            rec["bandwidth_bound_ns"] = rec["bytes_per_control_step"] / bw["copy_gb_per_s_median"]
        _log(f"storage {storage} k={k}: generate + build + time")
        got = generate_and_build(case, "le-desired", work, st, tuple(sets),
                                 tag=f"{storage}_k{k}")
        if isinstance(got, Controller):
            sfile = work / "states" / f"{case.robot}-walk.bin"
            chk = check_states(got, sfile)
            out = _driver(got, ["time", str(sfile), str(st.repeats * st.rounds),
                                repr(st.target_ms)])
            rec.update(ns_per_call_median=out["ns_per_call_median"],
                       ns_per_call_min=out["ns_per_call_min"],
                       ns_per_call_max=out["ns_per_call_max"], repeats=out["repeats"],
                       nonzero_status=out["nonzero"] + chk["nonzero"])
        else:
            rec["skipped"] = got["skipped"]
        if isinstance(got, Controller):
            taus[(storage, k)] = walk_torques(got, states)
            ref_tau = taus.get(("dense", 1))
            if ref_tau is not None:
                rec["torque_deviation_vs_dense"] = float(
                    np.max(np.linalg.norm(taus[(storage, k)] - ref_tau, axis=1))
                    / np.max(np.linalg.norm(ref_tau, axis=1)))
        _log(f"storage {storage} k={k}: sampled simulation, {st.sim_duration} s, C controller")
        try:
            res = simulate_run(sp.with_overrides(['sim.sensor="sampled"', *SIM_GAINS]),
                               duration=st.sim_duration, controller="c", progress=False,
                               diagnostics=False)
            s = res.summary
            rec["tracking"] = {k2: s[k2] for k2 in ("position_error_rms_last_s",
                                                    "force_error_rms", "diverged",
                                                    "diverged_at", "simulated_s")}
            rec["tracking"].update(controller="c", gains=list(SIM_GAINS))
        except Exception as e:  # noqa: BLE001 -- reported, not fatal to the benchmark
            rec["tracking"] = {"error": str(e).splitlines()[0][:200]}
        records.append(rec)
    return records


# --- the whole run --------------------------------------------------------------------------------

def run(robots: list[str], st: Settings, work: Path, peer_mode: str | None,
        peer_dir: Path, schemes: tuple[str, ...] = SCHEMES, progress=None) -> list[dict]:
    """Every robot in turn; `progress(records)` (if given) after each, e.g. to save them."""
    work.mkdir(parents=True, exist_ok=True)
    peer = None
    if peer_mode is not None:
        _log(f"building the Pinocchio peer ({peer_mode}; cached in {peer_dir})")
        peer = peer_build.build_peer(peer_dir, peer_mode)
    records = [machine_record(peer)]
    bw = None
    for robot in robots:
        try:
            case = load_case(robot, work)
            records += time_case(case, work, st, peer, schemes)
        except (SpecError, RuntimeError, OSError, ValueError) as e:  # reported; the run goes on
            _log(f"{robot}: failed: {e}")
            records.append({"kind": "error", "robot": robot, "error": str(e)[:2000]})
            continue
        if bw is None and case.built:
            bw = bandwidth_record(next(iter(case.built.values())))
            records.append(bw)
        if robot == "panda" and st.storage and "le-desired" in schemes:
            records += storage_study(case, work, st, bw)
        if progress is not None:
            progress(records)
    records[0]["loadavg_end"] = os.getloadavg()[0]
    return rederive(records)


# --- CLI ------------------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", default=None,
                   help="comma-separated: planar2, planar3, ur5, panda, chain<n> "
                        "(default: all four and chains 2, 4, 8, 12, 16, 24, 32)")
    p.add_argument("--quick", action="store_true",
                   help="planar2, panda, chains 2, 8, 16, 32 (ne only past 8), few repeats")
    p.add_argument("--schemes", default=",".join(SCHEMES), help="comma-separated schemes")
    p.add_argument("--json", default=None, metavar="FILE", help="write the records as JSON")
    p.add_argument("--plot", default=None, metavar="FILE",
                   help="write the bar chart (and FILE's stem + _chains: the growth plot)")
    p.add_argument("--markdown", default=None, metavar="FILE",
                   help="refresh the generated tables of this Markdown file "
                        "(docs/benchmarks.md)")
    p.add_argument("--peer", default="header-only", choices=("header-only", "linked", "none"),
                   help="the Pinocchio C++ peer build (header-only -O3 -march=native is the "
                        "fastest; about 4 minutes the first time, then cached)")
    p.add_argument("--peer-dir", default=os.environ.get(
        "AHC_PEER_DIR", str(Path(tempfile.gettempdir()) / "ahc-peer")),
        help="cache of the peer build")
    p.add_argument("--work", default=None, help="working directory (default: a temporary one)")
    p.add_argument("--repeats", type=int, default=None, help="timed blocks a round")
    p.add_argument("--no-storage", action="store_true", help="skip the le-desired storage study")
    p.add_argument("--no-variants", action="store_true",
                   help="skip the Panda variants (-O3 -march=native, shared estimates)")
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="time nothing: redo the derived records, plots and Markdown from a "
                        "saved run")


def _outputs(args, records: list[dict]) -> None:
    if args.plot:
        plot(records, args.plot)
    if args.markdown:
        write_markdown(records, args.markdown)
    print(markdown_tables(records))


def command(args) -> int:
    if args.from_json:
        records = rederive(json.loads(Path(args.from_json).read_text()))
        if args.json:
            Path(args.json).write_text(json.dumps(records, indent=1, default=float) + "\n")
        _outputs(args, records)
        return 0
    st = QUICK if args.quick else FULL
    if args.repeats is not None:
        if args.repeats < 1:
            raise SpecError("--repeats: must be at least 1")
        st = replace(st, repeats=args.repeats)
    if args.no_storage:
        st = replace(st, storage=False)
    if args.no_variants:
        st = replace(st, variants=False)
    robots = ([r.strip() for r in args.robots.split(",") if r.strip()] if args.robots
              else list(QUICK_ROBOTS if args.quick else FULL_ROBOTS))
    schemes = tuple(s.strip() for s in args.schemes.split(",") if s.strip())
    bad = [s for s in schemes if s not in SCHEMES]
    if bad:
        raise SpecError(f"--schemes: {', '.join(bad)} not among {', '.join(SCHEMES)}")
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="ahc-bench-"))
    peer_mode = None if args.peer == "none" else args.peer

    def save(records: list[dict]) -> None:
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(records, indent=1, default=float) + "\n")

    records = run(robots, st, work.resolve(), peer_mode, Path(args.peer_dir), schemes, save)
    save(records)
    _outputs(args, records)
    return 0
