"""The records `ahc bench` writes (a JSON list, each with a "kind"):
- machine: CPU, caches, compiler, flags, versions, load averages, the peer build (or why the
  peer is absent: peer_missing);
- generation: one generate-c + build through the CLI (cases.generate_and_build);
- check: every state through the controller once, the statuses counted;
- timing: one implementation on one robot (`Timer`): ns a call (median, min, max of the
  blocks), non-zero statuses, flops a step, instructions a call (callgrind, when counted);
- paired: one C controller and one peer implementation alternating block by block in one
  process (`paired_record`): the blocks of each and the ratios pair by pair;
- bandwidth, storage: the le-desired table study (storage.py);
- growth, crossover, target: derived from the others (report.py; `ahc bench --from-json`
  recomputes them)."""
from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from . import peer_build


class Timer:
    """Accumulates timed blocks (ns a call) of one implementation over the rounds."""

    def __init__(self, robot: str, n: int, impl: str, **extra):
        self.robot, self.n, self.impl, self.extra = robot, n, impl, extra
        self.blocks: list[float] = []
        self.nonzero = 0

    def record(self) -> dict:
        b = np.array(self.blocks)
        rec = {"kind": "timing", "robot": self.robot, "n": self.n, "impl": self.impl,
               "ns_per_call_median": float(np.median(b)), "ns_per_call_min": float(b.min()),
               "ns_per_call_max": float(b.max()), "repeats": int(b.size),
               "nonzero_status": self.nonzero, **self.extra}
        if rec.get("flops"):
            rec["flops_per_s"] = rec["flops"] / rec["ns_per_call_median"] * 1e9
        return rec


def paired_record(robot: str, n: int, impl: str, out: dict) -> dict:
    """The record of a peer `paired` run (peer_build.run_paired) of our `impl`."""
    a, b = np.array(out["ours"]), np.array(out["peer"])
    r = a / b
    return {"kind": "paired", "robot": robot, "n": n, "impl": impl, "peer_impl": out["impl"],
            "pairs": int(r.size), "ratio_median": float(np.median(r)),
            "ratio_min": float(r.min()), "ratio_max": float(r.max()),
            "ours_median": float(np.median(a)), "peer_median": float(np.median(b)),
            "nonzero_status": out["nonzero"], "ours": a.tolist(), "peer": b.tolist()}


def machine_record(peer: Path | None, peer_missing: str | None, flags: dict) -> dict:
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
    vg = subprocess.run(["valgrind", "--version"], capture_output=True, text=True).stdout.strip() \
        if shutil.which("valgrind") else None
    import casadi
    import pinocchio
    rec = {"kind": "machine", "cpu": cpu, "cores": os.cpu_count(), "caches": caches,
           "compiler": cc.splitlines()[0] if cc else "unknown", "c_flags": flags,
           "python": platform.python_version(), "numpy": np.__version__,
           "casadi": casadi.__version__, "pinocchio": pinocchio.__version__,
           "platform": platform.platform(), "valgrind": vg,
           "loadavg_start": os.getloadavg()[0], "peer_missing": peer_missing}
    if peer is not None:
        rec["peer"] = peer_build.peer_info(peer)
    return rec
