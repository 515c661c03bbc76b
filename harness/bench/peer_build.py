"""Build and run the C++ Pinocchio timing peer (harness/bench/peer/pinocchio_peer.cpp) of `ahc bench`.

The peer is compiled against the headers and libraries that the `pin` wheel installs under
<site-packages>/cmeel.prefix, plus the Eigen and urdfdom headers of `cmeel-eigen` and
`cmeel-urdfdom-headers` (the `bench` extra). Two build modes:

- "linked": -O2, linked against the wheel's libpinocchio_default (its explicit instantiations of
  rnea, crba, computeCoriolisMatrix, computeGeneralizedGravity, computeJointTorqueRegressor are
  what runs). About 1 minute to build. No -march=native: Eigen's alignment would then differ
  from the wheel's and the program crashes when it frees Data.
- "header-only": -O3 -march=native, Pinocchio's algorithms compiled from the headers with our
  flags (the fastest Pinocchio on these machines; about 4 minutes to build). It cannot parse URDF
  (the parser lives only in the shared library), so a linked helper, built beside it, saves the
  reduced model as text and the header-only binary loads that.
- "header-only-count": the same with -mno-avx512f, for instruction counts under callgrind
  (`count_peer`; Valgrind 3.19 cannot decode AVX-512's EVEX instructions).

Binaries are cached in <out_dir>/peer-build/ under a hash of the source, the compiler and the
flags, so a second `build_peer` with nothing changed costs nothing.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sysconfig
import tempfile
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).parent / "peer" / "pinocchio_peer.cpp"
STATES_MAGIC = 0x50434841  # "AHCP", as in the C++ source
STATE_KEYS = ("q", "dq", "dqr", "ddqr", "theta")  # order in the states file
IMPLS = ("pinocchio-rnea", "pinocchio-regressor", "pinocchio-le-online",
         "pinocchio-le-online-regressor")
CXX = os.environ.get("CXX", "g++")

# NDEBUG: Eigen's and Pinocchio's assertions off, as in the wheel's release build.
_COMMON = ["-std=c++17", "-DBOOST_MPL_LIMIT_LIST_SIZE=30", "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
           "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
           "-DNDEBUG", "-Wno-deprecated-declarations"]
# mode -> (optimisation flags, extra defines, libraries)
MODES = {
    "linked": (["-O2"],
               ["-DAHC_PEER_LINKED", "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
                "-DPINOCCHIO_WITH_URDFDOM", "-DPINOCCHIO_URDFDOM_HEADERS_MAJOR_VERSION=3",
                "-DPINOCCHIO_URDFDOM_HEADERS_MINOR_VERSION=0",
                "-DPINOCCHIO_URDFDOM_HEADERS_PATCH_VERSION=0"],
               ["-lpinocchio_parsers", "-lpinocchio_default", "-lboost_serialization",
                "-lboost_filesystem", "-lurdfdom_model"]),
    "header-only": (["-O3", "-march=native"], [], ["-lboost_serialization"]),
    # the instruction counts' build: the same without AVX-512 (Valgrind 3.19 cannot decode its
    # EVEX instructions); AVX2 and FMA stay
    "header-only-count": (["-O3", "-march=native", "-mno-avx512f"], [],
                          ["-lboost_serialization"]),
}


def cmeel_prefix() -> Path:
    """<site-packages>/cmeel.prefix, where the pin wheel puts its headers and libraries."""
    for base in (sysconfig.get_paths()["platlib"], sysconfig.get_paths()["purelib"]):
        pfx = Path(base) / "cmeel.prefix"
        if (pfx / "include" / "pinocchio").is_dir():
            return pfx
    raise RuntimeError("pinocchio headers not found under site-packages/cmeel.prefix "
                       "(pip install pin)")


def compile_command(mode: str, output: Path) -> list[str]:
    """The full compiler command line of one build mode."""
    if mode not in MODES:
        raise ValueError(f"peer build mode {mode!r}: expected one of {', '.join(MODES)}")
    pfx = cmeel_prefix()
    for sub, pkg in (("eigen3", "cmeel-eigen"), ("urdfdom_headers", "cmeel-urdfdom-headers")):
        if not (pfx / "include" / sub).is_dir():
            raise RuntimeError(f"the C++ peer needs {pkg} (pip install 'ahc[bench]')")
    opt, defines, libs = MODES[mode]
    incs = [f"-I{pfx / 'include' / d}" for d in ("", "eigen3", "urdfdom_headers", "urdfdom")]
    label = [f'-DAHC_PEER_BUILD="{mode}"', f'-DAHC_PEER_FLAGS="{" ".join([*opt, "-DNDEBUG"])}"']
    return ([CXX, *_COMMON, *opt, *defines, *label, *incs, str(SOURCE), "-o", str(output),
             f"-L{pfx / 'lib'}", f"-Wl,-rpath,{pfx / 'lib'}", *libs, "-ldl"])   # dl: `paired`


def _compiler_version() -> str:
    return subprocess.run([CXX, "--version"], capture_output=True, text=True,
                          check=True).stdout.splitlines()[0]


def _build_one(build_dir: Path, mode: str) -> Path:
    probe = compile_command(mode, Path("OUT"))
    key = hashlib.sha256("\0".join([SOURCE.read_text(), _compiler_version(), *probe])
                         .encode()).hexdigest()[:16]
    binary = build_dir / f"pinocchio_peer-{mode}-{key}"
    if binary.is_file():
        return binary
    build_dir.mkdir(parents=True, exist_ok=True)
    tmp = build_dir / f".{binary.name}.{os.getpid()}"
    proc = subprocess.run(compile_command(mode, tmp), capture_output=True, text=True)
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"building the Pinocchio peer ({mode}) failed:\n{proc.stderr[-4000:]}")
    tmp.replace(binary)  # atomic: a concurrent build never sees half a binary
    return binary


def build_peer(out_dir: str | Path, mode: str = "linked") -> Path:
    """Compile (or reuse) the peer in <out_dir>/peer-build; return the binary's path.

    mode "header-only" also builds the linked helper that converts URDF to a saved model; its
    path is written beside the binary in `<binary>.helper` (also for "header-only-count")."""
    build_dir = Path(out_dir) / "peer-build"
    if mode.startswith("header-only"):
        helper = _build_one(build_dir, "linked")
        binary = _build_one(build_dir, mode)
        Path(f"{binary}.helper").write_text(str(helper))
        return binary
    return _build_one(build_dir, mode)


def peer_info(binary: str | Path) -> dict:
    """{"build", "flags", "eigen"} as the binary reports them."""
    out = subprocess.run([str(binary), "info"], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def write_states(path: str | Path, states: dict[str, np.ndarray]) -> None:
    """The binary states file of the peer.

    states: q, dq, dqr, ddqr (N, nv) (q in joint angles, URDF order after locking; continuous
    joints as one angle) and theta (N, 10 nv) the estimates theta^ (Pinocchio's order a link)."""
    arrs = [np.ascontiguousarray(states[k], dtype=np.float64) for k in STATE_KEYS]
    n_states, nv = arrs[0].shape
    for key, a in zip(STATE_KEYS, arrs):
        want = (n_states, 10 * nv if key == "theta" else nv)
        if a.shape != want:
            raise ValueError(f"peer states[{key!r}]: shape {a.shape}, expected {want}")
    with open(path, "wb") as f:
        np.array([STATES_MAGIC, n_states, nv, 10 * nv], dtype=np.int64).tofile(f)
        for a in arrs:
            a.tofile(f)


def _lock_args(locked: dict) -> list[str]:
    return [f"{name}={float(value)!r}" for name, value in locked.items()]


def _run(binary: Path, args: list[str]) -> str:
    proc = subprocess.run([str(binary), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{binary.name} {args[0]} failed: {proc.stderr.strip()[-2000:]}")
    return proc.stdout


def _model_args(binary: Path, urdf: str | Path, locked: dict,
                work: Path) -> tuple[list[str], list[str]]:
    """(model, lock) arguments; a header-only binary gets a model saved by its linked helper."""
    helper = Path(f"{binary}.helper")
    if not helper.is_file():
        return [str(urdf)], _lock_args(locked)
    saved = work / "model.txt"
    _run(Path(helper.read_text().strip()), ["save", str(urdf), str(saved), *_lock_args(locked)])
    return [str(saved)], []


def _invoke(binary, urdf, locked, states, cmd: str, extra: list[str]) -> list[dict]:
    binary = Path(binary)
    with tempfile.TemporaryDirectory(prefix="ahc-peer-") as tmp:
        work = Path(tmp)
        model, locks = _model_args(binary, urdf, locked, work)
        write_states(work / "states.bin", states)
        out = _run(binary, [cmd, *model, str(work / "states.bin"), *extra, *locks])
    return json.loads(out)


def run_peer(binary: str | Path, urdf: str | Path, locked: dict,
             states: dict[str, np.ndarray], repeats: int = 7,
             target_ms: float = 20.0) -> list[dict]:
    """Time the Pinocchio implementations on `states` (see write_states), alternating them.

    Returns one record an implementation: impl (pinocchio-rnea, pinocchio-regressor,
    pinocchio-le-online, pinocchio-le-online-regressor), n, ns_per_call_median/min/max over
    `repeats` blocks of about `target_ms` each, repeats, calls_per_repeat, states, build, flags,
    checksum."""
    if repeats < 1:
        raise ValueError("repeats must be at least 1")
    return _invoke(binary, urdf, locked, states, "time", [str(int(repeats)), repr(target_ms)])


def run_paired(binary: str | Path, urdf: str | Path, locked: dict,
               states: dict[str, np.ndarray], plugin: Path, our_states: Path, impl: str,
               repeats: int, target_ms: float) -> dict:
    """Our step (`plugin`: driver.compile_plugin, on `our_states`) and the peer's `impl`
    alternating block by block in one process (cmd_paired in the C++ source): {impl, n,
    repeats, calls_ours, calls_peer, nonzero, checksum, ours, peer}, ours and peer the ns a call
    of each block, pair by pair."""
    return _invoke(binary, urdf, locked, states, "paired",
                   [str(plugin), str(our_states), impl, str(int(repeats)), repr(target_ms)])


def count_peer(binary: str | Path, urdf: str | Path, locked: dict,
               states: dict[str, np.ndarray], impls: tuple[str, ...] = IMPLS) -> dict:
    """impl -> instructions a call (callgrind, every state once, the second of two passes:
    see cmd_count in the C++ source). `binary`: a "header-only-count" build."""
    binary = Path(binary)
    out = {}
    with tempfile.TemporaryDirectory(prefix="ahc-peer-") as tmp:
        work = Path(tmp)
        model, locks = _model_args(binary, urdf, locked, work)
        write_states(work / "states.bin", states)
        for impl in impls:
            total, _ = callgrind(work / "cg.out", "ahc_count_pass",
                                 [str(binary), "count", *model, str(work / "states.bin"), impl,
                                  *locks], f"the peer ({impl})")
            out[impl] = total / len(states["q"])
    return out


def callgrind(out: Path, function: str, cmd: list[str], what: str) -> tuple[int, str]:
    """(instructions executed inside `function`, the program's stdout): cmd under callgrind."""
    res = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                          f"--toggle-collect={function}", *cmd], capture_output=True, text=True)
    m = re.search(r"Collected : (\d+)", res.stderr)
    if res.returncode != 0 or m is None:
        raise RuntimeError(f"callgrind of {what} failed: {res.stderr[-800:]}")
    return int(m.group(1)), res.stdout


def check_peer(binary: str | Path, urdf: str | Path, locked: dict,
               states: dict[str, np.ndarray], k: int = 3) -> list[dict]:
    """The peer's outputs for the first k states: rnea (nv,), regressor (nv, 10 nv), le_tau,
    le_dtheta, slotine_li (nv, 10 nv), ler_tau, ler_dtheta, as nested lists."""
    return _invoke(binary, urdf, locked, states, "check", [str(int(k))])


def have_toolchain() -> bool:
    """True when a C++ compiler and the peer's headers are present."""
    try:
        compile_command("linked", Path("x"))
    except RuntimeError:
        return False
    return shutil.which(CXX) is not None


# --- the bench's peer jobs ----------------------------------------------------------------------

# our scheme -> the peer implementations its step is paired with (the targets' comparisons)
PAIRS = {"ne": ("pinocchio-rnea",), "le-online": ("pinocchio-regressor", "pinocchio-le-online")}


def peer_states(case, states: dict) -> dict:
    """The peer's inputs from the bench states: q, dq, dqr, ddqr, theta (the spec's theta0)."""
    return {"q": states["q"], "dq": states["dq"], "dqr": states["dqr"],
            "ddqr": states["ddqr"], "theta": states["theta"][:, :case.model.p]}


def peer_job(case, binary: Path, states: dict, settings, timers: dict, make_timer):
    """One round of the peer's implementations (it alternates them itself): each of its blocks
    is a block, as each of the C driver's is, so that medians and minima compare like with like.
    make_timer(impl) makes the implementation's records.Timer the first time."""
    rob = case.model.robot
    pst = peer_states(case, states)

    def run():
        for rec in run_peer(binary, rob.urdf, case.spec["robot.locked_joints"], pst,
                            repeats=settings.repeats, target_ms=settings.target_ms):
            if rec["impl"] not in timers:
                timers[rec["impl"]] = make_timer(rec["impl"])
            t = timers[rec["impl"]]
            t.blocks += rec["blocks"]
            t.extra.update(build=rec["build"], flags=rec["flags"],
                           calls_per_repeat=rec["calls_per_repeat"], states=rec["states"])
    return run
