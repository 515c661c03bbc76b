"""The timed implementations of `ahc bench` other than the Pinocchio peer (peer_build.py):
- the C timing driver (harness/bench/driver.c) compiled with each generated controller: `check`
  (every state through NAME_step once, statuses counted), `time` (blocks of about target_ms of
  calls cycled over the states; the state re-initialised at each pass), `bandwidth` (stream
  read and memcpy over a buffer far beyond the caches);
- instruction counts: the driver's `check` under callgrind, collecting inside NAME_step only,
  divided by the calls. Valgrind 3.19 cannot decode AVX-512 (EVEX) instructions, so a native
  controller is counted from a build with -mno-avx512f added (AVX2 and FMA stay); its times are
  of the real native build;
- NAME_step through ctypes (pointers prepared beforehand) and the Python reference controllers.
Each job appends blocks (ns a call) to a records.Timer."""
from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from harness.compiled import build as cbuild
from harness.compiled.generate import reference_of
from harness.oracle.controllers import make_controller
from harness.oracle.trajectory import Trajectory

from .peer_build import callgrind
from .records import Timer

DRIVER = Path(__file__).with_name("driver.c")
COUNT_EXTRA = ("-mno-avx512f",)       # native builds, for callgrind (module docstring)


def compile_driver(name: str, directory: Path, build_dir: Path, flags: tuple) -> Path:
    driver = build_dir / "bench_driver"
    proc = subprocess.run(["gcc", *flags, f"-DAHC_NAME={name}", "-I", str(directory),
                           str(DRIVER), str(build_dir / f"lib{name}.a"), "-lm", "-o",
                           str(driver)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the timing driver for {name} failed:\n{proc.stderr}")
    return driver


def compile_plugin(name: str, directory: Path, build_dir: Path, flags: tuple) -> Path:
    """driver.c as the plugin of the peer's `paired` command (its header): the controller's
    objects linked in, bound to themselves (-Bsymbolic), so its calls are the direct ones of
    the driver's executable."""
    plugin = build_dir / "bench_plugin.so"
    proc = subprocess.run(["gcc", *flags, "-fPIC", "-fvisibility=hidden", "-shared",
                           "-Wl,-Bsymbolic", "-DAHC_PLUGIN", f"-DAHC_NAME={name}", "-I",
                           str(directory), str(DRIVER), str(build_dir / f"lib{name}.a"), "-lm",
                           "-o", str(plugin)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the timing plugin for {name} failed:\n{proc.stderr}")
    return plugin


def counting_build(name: str, directory: Path, profile: str) -> Path | None:
    """The driver that callgrind runs: the `ahc build` one for portable, a build without
    AVX-512 for native (DIR/build-count). None without valgrind."""
    if shutil.which("valgrind") is None:
        return None
    if profile != "native":
        return directory / "build" / "bench_driver"
    bdir = directory / "build-count"
    cbuild.build(directory, bdir, profile=profile, extra=COUNT_EXTRA)
    return compile_driver(name, directory, bdir, (*cbuild.flags_of(profile), *COUNT_EXTRA))


def run_driver(driver: Path, args: list[str]) -> dict:
    proc = subprocess.run([str(driver), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{driver} {' '.join(args)}: {proc.stderr.strip()}")
    return json.loads(proc.stdout)


def check_states(ctrl, states_file: Path) -> dict:
    """Every state through NAME_step once: {steps, nonzero, statuses, checksum}."""
    return run_driver(ctrl.driver, ["check", str(states_file)])


def count_instructions(ctrl, states_file: Path) -> float | None:
    """Instructions a NAME_step call (callgrind over the driver's `check`), or None."""
    if ctrl.counter is None:
        return None
    total, stdout = callgrind(ctrl.directory / "build" / "callgrind.out", f"{ctrl.name}_step",
                              [str(ctrl.counter), "check", str(states_file)], ctrl.name)
    return total / json.loads(stdout)["steps"]


def c_job(ctrl, states_file: Path, settings, timer: Timer):
    def run():
        out = run_driver(ctrl.driver, ["time", str(states_file), str(settings.repeats),
                                       repr(settings.target_ms)])
        timer.blocks += out["blocks"]
        timer.nonzero += out["nonzero"]
        timer.extra.update(calls_per_repeat=out["calls_per_repeat"], states=out["states"])
    return run


def ctypes_job(ctrl, states: dict, settings, timer: Timer):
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
        for _ in range(settings.repeats):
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


def python_job(case, scheme: str, states: dict, settings, timer: Timer):
    """The reference controller's step (harness.oracle.controllers), the spec as shipped."""
    sp = case.spec.with_overrides([f'controller.scheme="{scheme}"'])
    ref = reference_of(case.model)
    traj = Trajectory(sp, ref)
    ctrl = make_controller(sp, ref, traj)
    theta0 = ctrl.theta.copy()
    N = len(states["t"])

    def run():
        ctrl.step(float(states["t"][0]), states["q"][0], states["dq"][0], states["force"][0])
        for _ in range(settings.repeats):
            t0 = time.perf_counter_ns()
            for k in range(settings.python_calls):
                i = k % N
                if i == 0:
                    ctrl.theta = theta0.copy()
                ctrl.step(float(states["t"][i]), states["q"][i], states["dq"][i],
                          states["force"][i])
            timer.blocks.append((time.perf_counter_ns() - t0) / settings.python_calls)
        timer.extra.update(calls_per_repeat=settings.python_calls,
                           states=min(N, settings.python_calls))
    return run


def bandwidth_record(ctrl, mbytes: int = 512, repeats: int = 5) -> dict:
    """Stream-read and memcpy bandwidth measured by the driver, over a buffer far beyond L2."""
    out = run_driver(ctrl.driver, ["bandwidth", str(mbytes), str(repeats)])
    return {"kind": "bandwidth", **out}
