"""Register pressure of the step's CasADi stages, read from a generated NAME_casadi.c: the
figures docs/benchmarks.md ("Stop 26") and codegen/emit/casadi_c.py quote. For each stage:
its statements, the variables it declares, the values live on average and at most (a value is
live from its assignment to its last read), those live across more than LONG statements and how
many of them are also stored to a result (what `read_back` reads back instead of a spill).

    python -m harness.studies.pressure generated/panda_plane_ne/panda_plane_ne_casadi.c
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from codegen.emit import casadi_c

LONG = 100
_NAME = re.compile(r"\ba\d+\b")


def pressure(c: str) -> dict[str, dict]:
    out = {}
    for name, body in casadi_c.stage_bodies(c).items():
        nodes, deps, users, stores, _ = casadi_c.stage_graph(body)
        n = len(nodes)
        span = [max(us) - i if us else 0 for i, us in enumerate(users)]
        live = [0] * (n + 1)
        for i, s in enumerate(span):
            live[i] += s > 0
            live[i + s] -= s > 0
        for k in range(1, n + 1):
            live[k] += live[k - 1]
        long = [i for i, s in enumerate(span) if s > LONG]
        out[name] = {"statements": n,
                     "variables": sum(len(_NAME.findall(ln)) for ln in body
                                      if ln.startswith("  casadi_real ")),
                     "live_mean": sum(live[:n]) / max(n, 1), "live_max": max(live[:n], default=0),
                     f"live_over_{LONG}": len(long),
                     "of_them_stored": sum(i in stores for i in long)}
    return out


def main(argv: list[str]) -> int:
    for path in argv:
        for name, r in pressure(Path(path).read_text()).items():
            print(f"{name}: " + ", ".join(f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}"
                                           for k, v in r.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
