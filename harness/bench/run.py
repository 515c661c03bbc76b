"""`ahc bench`: the compiled controllers timed against their peers, in one run.

For each robot (built-in examples and the synthetic chains of chains.py) and scheme:
1. generate-c and build every variant through the CLI, as a user would (cases.py: the spec as
   shipped and the paper's law, each at build.profile portable and native);
2. pre-generate random states near the desired trajectory, ON the constraint, so every step
   must return 0 (checked and counted);
3. time, alternating the implementations round by round on the same states: the C controllers
   through the timing driver, NAME_step through ctypes, the Python reference controllers
   (driver.py), the Pinocchio C++ peer (peer_build.py); then each C controller paired with its
   Pinocchio counterpart, block by block in one process (the peer's `paired`: the ratios of
   the targets, measured in the same conditions); and count each C controller's and the
   peer's instructions a call with callgrind;
4. derive the targets, growth exponents on the chains, the le-desired storage study (Panda,
   storage.py) and the memory-bandwidth bound (report.py).

Output: JSON (records.py says what each kind of record holds), plots, and the generated part of
docs/benchmarks.md. Timings are never asserted anywhere; the machines are noisy.

The peer: `--peer header-only` (the default: Pinocchio's algorithms compiled with -O3
-march=native, the fastest build) or `linked`; when it cannot be built the run goes on without
it and the report says which columns are absent and why; `--peer none` skips it.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from codegen.errors import SpecError
from harness.compiled import build as cbuild

from . import cases, driver, peer_build, storage
from .cases import CONFIGS, PROFILES, _log
from .records import Timer, machine_record, paired_record
from .report import markdown_tables, plot, rederive, write_markdown

CHAINS = (2, 4, 8, 12, 16, 24, 32)
WORK_GB = 4        # what a whole run writes into its working directory (measured, stop 26)
SCHEMES = ("ne", "le-online", "le-desired")
VARIANT_ROBOTS = ("panda",)          # also shared estimates (native, as shipped)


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
    profiles: tuple = PROFILES              # build profiles of the built-in examples
    chain_profiles: tuple = ("native",)     # and of the chains
    configs: tuple = tuple(CONFIGS)         # builtin (as shipped) and paper
    variants: bool = True   # Panda also with shared estimates
    count: bool = True      # callgrind instruction counts


FULL = Settings(repeats=3, rounds=3, target_ms=10.0, states=500, python_calls=30,
                gen_timeout=60.0, desired_duration=1.0, ne_only_above=10 ** 6, storage=True,
                sim_duration=1.0)
QUICK = Settings(repeats=3, rounds=2, target_ms=5.0, states=256, python_calls=10,
                 gen_timeout=60.0, desired_duration=0.3, ne_only_above=8, storage=False,
                 sim_duration=0.5, profiles=("portable",), variants=False)
QUICK_ROBOTS = ("planar2", "panda", "chain2", "chain8", "chain16", "chain32")
FULL_ROBOTS = tuple(cases.EXAMPLES) + tuple(f"chain{n}" for n in CHAINS)


def _variants(case: cases.Case, st: Settings, schemes: tuple) -> list[tuple]:
    """(scheme, config, profile, sets, tag) of every C controller to build for a robot."""
    profiles = st.chain_profiles if case.robot.startswith("chain") else st.profiles
    out = [(s, c, p, (), "") for s in schemes for c in st.configs for p in profiles]
    if st.variants and case.robot in VARIANT_ROBOTS:
        out += [(s, "builtin", "native", ('controller.estimates="shared"',), "shared")
                for s in ("ne", "le-online") if s in schemes]
    return out


def time_case(case: cases.Case, work: Path, st: Settings, peer: Path | None,
              counter: Path | None, schemes: tuple) -> list[dict]:
    """Generate, build, check, count and time every implementation of one robot."""
    records, jobs, timers = [], [], {}
    n = case.model.n
    states = cases.make_states(case, st.states)
    sdir = work / "states"
    sdir.mkdir(parents=True, exist_ok=True)
    files = {walk: sdir / f"{case.robot}{'-walk' if walk else ''}.bin" for walk in (False, True)}
    cases.write_states(files[False], states, False)
    # le-desired walks its 1 s table: its states follow it (at random times, their errors were
    # large enough to take the update's slow path at every step)
    cases.write_states(files[True], cases.make_states(
        case, st.states, times=cases.walk_times(case, st.states, st.desired_duration)), True)
    for scheme, config, profile, sets, tag in _variants(case, st, schemes):
        if scheme != "ne" and n > st.ne_only_above:
            records.append({"kind": "generation", "robot": case.robot, "n": n, "scheme": scheme,
                            "impl": cases.impl_name(scheme, config, profile, tag), "ok": False,
                            "skipped": f"--quick: ne only above n = {st.ne_only_above}"})
            continue
        impl = cases.impl_name(scheme, config, profile, tag)
        _log(f"{case.robot}: generate-c + build {impl}")
        got = cases.generate_and_build(case, scheme, work, st, config, profile, sets, tag)
        if isinstance(got, dict):
            _log(f"{case.robot} {impl}: skipped ({_gist(got['skipped'])})")
            records.append(got)
            continue
        case.built[impl] = got
        records.append(got.generation)
        sfile = files[scheme == "le-desired"]
        chk = driver.check_states(got, sfile)
        records.append({"kind": "check", "robot": case.robot, "n": n, "impl": impl, **chk})
        t = timers[impl] = Timer(case.robot, n, impl, scheme=scheme, config=config,
                                 profile=profile, flags=got.flags,
                                 flops=got.manifest["step_flops"]["total"],
                                 ram_bytes=got.manifest["bytes"]["state"],
                                 rom_table_bytes=got.manifest["bytes"]["table"])
        if st.count and got.counter is not None:
            t.extra["instructions"] = driver.count_instructions(got, sfile)
            t.extra["count_flags"] = got.flags + (" " + " ".join(driver.COUNT_EXTRA)
                                                  if profile == "native" else "")
        jobs.append(driver.c_job(got, sfile, st, t))
        if impl == "c-ne":
            tc = timers["c-ne-ctypes"] = Timer(case.robot, n, "c-ne-ctypes", scheme="ne")
            jobs.append(driver.ctypes_job(got, states, st, tc))
    for scheme in schemes:
        if scheme == "ne" or n <= st.ne_only_above:
            tp = timers[f"python-{scheme}"] = Timer(case.robot, n, f"python-{scheme}",
                                                    scheme=scheme, config="builtin")
            jobs.append(driver.python_job(case, scheme, states, st, tp))
    if peer is not None:
        jobs.append(peer_build.peer_job(case, peer, states, st, timers,
                                        lambda impl: Timer(case.robot, n, impl)))
    _log(f"{case.robot}: timing {len(jobs)} jobs x {st.rounds} rounds")
    for r in range(st.rounds):
        for k in range(len(jobs)):
            jobs[(k + r) % len(jobs)]()     # rotate the order: slow drifts spread out
    if peer is not None:
        records += paired(case, peer, states, st, files[False])
    if counter is not None and st.count:
        _log(f"{case.robot}: callgrind of the Pinocchio peer")
        counts = peer_build.count_peer(counter, case.model.robot.urdf,
                                       case.spec["robot.locked_joints"],
                                       peer_build.peer_states(case, states))
        for impl, ins in counts.items():
            if impl in timers:
                timers[impl].extra.update(instructions=ins,
                                          count_flags=peer_build.peer_info(counter)["flags"])
    return records + [t.record() for t in timers.values()]


def paired(case: cases.Case, peer: Path, states: dict, st: Settings,
           states_file: Path) -> list[dict]:
    """Each C controller whose scheme the peer has a counterpart of (peer_build.PAIRS) and that
    counterpart, block by block in one process: repeats x rounds pairs of about target_ms."""
    rob, out = case.model.robot, []
    pst = peer_build.peer_states(case, states)
    for impl, ctrl in case.built.items():
        pairs = peer_build.PAIRS.get(ctrl.scheme, ())
        if not pairs:
            continue
        _log(f"{case.robot}: {impl} paired with {', '.join(pairs)}")
        plugin = driver.compile_plugin(ctrl.name, ctrl.directory, ctrl.directory / "build",
                                       tuple(cbuild.flags_of(ctrl.profile)))
        for peer_impl in pairs:
            got = peer_build.run_paired(peer, rob.urdf, case.spec["robot.locked_joints"], pst,
                                        plugin, states_file, peer_impl, st.repeats * st.rounds,
                                        st.target_ms)
            out.append(paired_record(case.robot, case.model.n, impl, got))
    return out


def _gist(why: str) -> str:
    """A skip's reason on one line: its stage and the child's last line, where the error is
    (warnings come first)."""
    lines = why.strip().splitlines()
    return lines[0][:160] if len(lines) == 1 else f"{why.split(':', 1)[0]}: {lines[-1][-160:]}"


def _peer(mode: str | None, peer_dir: Path, count: bool) -> tuple[Path | None, Path | None,
                                                                 str | None]:
    """(timing binary, counting binary, why the peer is absent)."""
    if mode is None:
        return None, None, "--peer none"
    try:
        _log(f"building the Pinocchio peer ({mode}; cached in {peer_dir})")
        peer = peer_build.build_peer(peer_dir, mode)
        counter = None
        if count and mode == "header-only" and shutil.which("valgrind"):
            counter = peer_build.build_peer(peer_dir, "header-only-count")
        return peer, counter, None
    except (RuntimeError, OSError, FileNotFoundError) as e:
        why = f"the {mode} peer could not be built: {str(e).splitlines()[0][:300]}"
        _log(why + "; the run goes on without it")
        return None, None, why


def run(robots: list[str], st: Settings, work: Path, peer_mode: str | None,
        peer_dir: Path, schemes: tuple[str, ...] = SCHEMES, progress=None) -> list[dict]:
    """Every robot in turn; `progress(records)` (if given) after each, e.g. to save them."""
    work.mkdir(parents=True, exist_ok=True)
    cases.compile_sources()
    peer, counter, missing = _peer(peer_mode, peer_dir, st.count)
    flags = {p: " ".join(cbuild.flags_of(p)) for p in PROFILES}
    records = [machine_record(peer, missing, flags)]
    bw = None
    for robot in robots:
        try:
            case = cases.load_case(robot, work)
            records += time_case(case, work, st, peer, counter, schemes)
        except (SpecError, RuntimeError, OSError, ValueError) as e:  # reported; the run goes on
            _log(f"{robot}: failed: {e}")
            records.append({"kind": "error", "robot": robot, "error": str(e)[:2000]})
            continue
        if bw is None and case.built:
            bw = driver.bandwidth_record(next(iter(case.built.values())))
            records.append(bw)
        if robot == "panda" and st.storage and "le-desired" in schemes:
            records += storage.storage_study(case, work, st, bw)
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
                        "fastest; about 4 minutes the first time, then cached; when it cannot "
                        "be built the report says so and the run goes on)")
    p.add_argument("--peer-dir", default=os.environ.get(
        "AHC_PEER_DIR", str(Path(tempfile.gettempdir()) / "ahc-peer")),
        help="cache of the peer build")
    p.add_argument("--work", default=None,
                   help="working directory, kept (default: a temporary one, removed at the end)")
    p.add_argument("--repeats", type=int, default=None, help="timed blocks a round")
    p.add_argument("--no-storage", action="store_true", help="skip the le-desired storage study")
    p.add_argument("--no-variants", action="store_true",
                   help="skip the Panda variants (shared estimates)")
    p.add_argument("--no-count", action="store_true", help="skip the callgrind counts")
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
    if args.no_count:
        st = replace(st, count=False)
    robots = ([r.strip() for r in args.robots.split(",") if r.strip()] if args.robots
              else list(QUICK_ROBOTS if args.quick else FULL_ROBOTS))
    for robot in robots:
        cases.check_robot(robot)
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

    work.mkdir(parents=True, exist_ok=True)
    free_gb = shutil.disk_usage(work).free / 1e9
    if free_gb < 1.25 * WORK_GB:
        _log(f"warning: {free_gb:.1f} GB free under {work}; a whole run writes about {WORK_GB} GB")
    try:
        records = run(robots, st, work.resolve(), peer_mode, Path(args.peer_dir), schemes, save)
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)
    save(records)
    _outputs(args, records)
    return 0
