"""The derived half of `ahc bench`: from the measured records (harness/bench.py) to the targets
of issue 5 as ratios, growth exponents and the ne/le-online crossover on the chains, the plots,
and the generated tables of docs/benchmarks.md. Pure functions of the records, so a saved run
can be re-derived without timing anything (`ahc bench --from-json`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

DESIRED_STORAGE = "sparse"           # smallest lossless table storage: the timed le-desired


# --- derived: targets, growth -------------------------------------------------------------------

def _t(records: list[dict], robot: str, impl: str, stat: str = "median") -> float | None:
    for r in records:
        if r.get("kind") == "timing" and r["robot"] == robot and r["impl"] == impl:
            return r[f"ns_per_call_{stat}"]
    return None


def growth(records: list[dict]) -> list[dict]:
    """Growth exponent b of t = a n^b for every implementation timed on two or more chains."""
    out = []
    impls = sorted({r["impl"] for r in records if r.get("kind") == "timing"
                    and r["robot"].startswith("chain")})
    for impl in impls:
        rows = sorted((r["n"], r["ns_per_call_median"], r["ns_per_call_min"],
                       r.get("flops") or np.nan) for r in records
                      if r.get("kind") == "timing" and r["robot"].startswith("chain")
                      and r["impl"] == impl)
        if len(rows) < 2:
            continue
        n, t, tmin, fl = np.array(rows, float).T
        ln = np.log(n)
        b, loga = np.polyfit(ln, np.log(t), 1)
        big = n >= 8
        b8 = float(np.polyfit(ln[big], np.log(t[big]), 1)[0]) if big.sum() >= 2 else None
        # the exponent of CasADi's operation count: what the timing exponents estimate,
        # free of the machine's noise
        bf = (float(np.polyfit(ln, np.log(fl), 1)[0]) if np.all(np.isfinite(fl)) else None)
        out.append({"kind": "growth", "impl": impl, "exponent": float(b),
                    "exponent_n_ge_8": b8,
                    "exponent_min_blocks": float(np.polyfit(ln, np.log(tmin), 1)[0]),
                    "exponent_flops": bf, "coefficient_ns": float(np.exp(loga)),
                    "n": n.astype(int).tolist(), "ns": t.tolist()})
    return out


def _target(name: str, value: float | None, limit: float, sense: str, what: str) -> dict:
    """ratio = value / limit for "<=" targets, limit / value for ">=" ones: <= 1 passes."""
    if value is None:
        return {"kind": "target", "target": name, "what": what, "value": None, "limit": limit,
                "sense": sense, "ratio": None, "pass": None}
    ratio = value / limit if sense == "<=" else limit / value
    return {"kind": "target", "target": name, "what": what, "value": value, "limit": limit,
            "sense": sense, "ratio": ratio, "pass": bool(ratio <= 1.0)}


def _div(a, b):
    return None if a is None or b is None else a / b


def targets(records: list[dict], stat: str = "median") -> list[dict]:
    """The issue's targets from the medians (stat "min": from the fastest blocks, which
    contention on a loaded machine can only slow down; reported beside the medians)."""
    P = "panda"
    ne, rnea = _t(records, P, "c-ne", stat), _t(records, P, "pinocchio-rnea", stat)
    leo, reg = _t(records, P, "c-le-online", stat), _t(records, P, "pinocchio-regressor", stat)
    pleo, led = _t(records, P, "pinocchio-le-online", stat), _t(records, P, "c-le-desired", stat)
    out = [
        _target("ne-vs-rnea", _div(ne, rnea), 0.5, "<=", "c-ne / pinocchio-rnea (Panda)"),
        _target("le-online-vs-regressor", _div(leo, reg), 0.25, "<=",
                "c-le-online / pinocchio-regressor (Panda)"),
        _target("le-online-vs-route", _div(pleo, leo), 10.0, ">=",
                "pinocchio-le-online / c-le-online (Panda)"),
        _target("le-desired-ns", led, 150.0, "<=",
                f"c-le-desired step, ns (Panda, {DESIRED_STORAGE} table)"),
        _target("ne-linear", _div(_t(records, "chain32", "c-ne", stat),
                                  _t(records, "chain16", "c-ne", stat)),
                2.2, "<=", "c-ne t(32) / t(16) (chains)"),
    ]
    if stat == "median":
        fl = {n: next((r.get("flops") for r in records if r.get("kind") == "timing"
                       and r["robot"] == f"chain{n}" and r["impl"] == "c-ne"), None)
              for n in (16, 32)}
        out.append(_target("ne-linear-flops", _div(fl[32], fl[16]), 2.2, "<=",
                           "c-ne operation count (32) / (16) (chains)"))
        # each chain's c-ne time over Pinocchio's O(n) rnea on the same chain in the same
        # rounds, times rnea's ideal 2: the ratio with the machine's drift between robots removed
        rel = {n: _div(_t(records, f"chain{n}", "c-ne"), _t(records, f"chain{n}",
                                                              "pinocchio-rnea"))
               for n in (16, 32)}
        out.append(_target("ne-linear-vs-rnea", None if None in rel.values() else
                           2.0 * rel[32] / rel[16], 2.2, "<=",
                           "c-ne t(32) / t(16), each over pinocchio-rnea, x 2 (chains)"))
    if stat != "median":
        for t in out:
            t.update(target=t["target"] + "@" + stat, what=t["what"] + f" [{stat} blocks]")
        return out
    worst = None
    for r in records:
        if r.get("kind") == "timing" and r["impl"].startswith("python-"):
            c = _t(records, r["robot"], "c-" + r["impl"][7:])
            if c:
                x = r["ns_per_call_median"] / c
                if worst is None or x < worst[0]:
                    worst = (x, r["robot"], r["impl"][7:])
    out.append(_target("python-vs-c", worst[0] if worst else None, 100.0, ">=",
                       "python / C step, the smallest over robots and schemes"
                       + (f" ({worst[1]} {worst[2]})" if worst else "")))
    gen = next((r for r in records if r.get("kind") == "generation" and r["robot"] == P
                and r["scheme"] == "ne" and r.get("ok")), None)
    out.append(_target("generate-build-panda", None if gen is None else
                       gen["generate_cpu_s"] + gen["build_cpu_s"], 5.0, "<=",
                       "generate-c + build of panda-plane (ne), CPU s on one core"))
    return out


def crossover(records: list[dict]) -> dict:
    """The chain n from which c-ne is faster than c-le-online (measured), and the n where their
    fitted power laws cross."""
    ns = sorted({r["n"] for r in records if r.get("kind") == "timing"
                 and r["robot"].startswith("chain")})
    measured = None
    for n in ns:
        a, b = _t(records, f"chain{n}", "c-ne"), _t(records, f"chain{n}", "c-le-online")
        if a is not None and b is not None and a < b:
            measured = n
            break
    g = {r["impl"]: r for r in growth(records)}
    fitted = None
    if "c-ne" in g and "c-le-online" in g and g["c-ne"]["exponent"] != g["c-le-online"]["exponent"]:
        a1, b1 = g["c-ne"]["coefficient_ns"], g["c-ne"]["exponent"]
        a2, b2 = g["c-le-online"]["coefficient_ns"], g["c-le-online"]["exponent"]
        fitted = float((a1 / a2) ** (1.0 / (b2 - b1)))
    fewer = None
    for n in ns:
        fa = next((r.get("flops") for r in records if r.get("kind") == "timing"
                   and r["robot"] == f"chain{n}" and r["impl"] == "c-ne"), None)
        fb = next((r.get("flops") for r in records if r.get("kind") == "timing"
                   and r["robot"] == f"chain{n}" and r["impl"] == "c-le-online"), None)
        if fa and fb and fa < fb:
            fewer = n
            break
    return {"kind": "crossover", "ne_faster_from_n": measured, "fitted_crossing_n": fitted,
            "ne_fewer_flops_from_n": fewer}


# --- output ---------------------------------------------------------------------------------------

def plot(records: list[dict], path: str | Path) -> list[Path]:
    """<path>: ns a call by robot and implementation; <stem>_chains<suffix>: t vs n (log-log)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tim = [r for r in records if r.get("kind") == "timing"]
    robots = [r for r in dict.fromkeys(x["robot"] for x in tim) if not r.startswith("chain")]
    impls = list(dict.fromkeys(x["impl"] for x in tim))
    fig, ax = plt.subplots(figsize=(13, 5))
    w = 0.8 / max(len(impls), 1)
    colours = plt.get_cmap("tab20")
    for j, impl in enumerate(impls):
        ys = [_t(records, rb, impl) for rb in robots]
        xs = [i + j * w for i, y in enumerate(ys) if y is not None]
        ax.bar(xs, [y for y in ys if y is not None], w, label=impl, color=colours(j % 20))
    ax.set_xticks([i + 0.4 - w / 2 for i in range(len(robots))], robots)
    ax.set_yscale("log")
    ax.set_ylabel("ns per call (median)")
    ax.set_title("one control step (C, Python) and the Pinocchio peers")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out = [path]
    chain_path = path.with_name(path.stem + "_chains" + path.suffix)
    fig, ax = plt.subplots(figsize=(7, 5))
    style = {"c": "o-", "pinocchio": "s:", "python": "^--"}
    for g in growth(records):
        ax.loglog(g["n"], g["ns"], style[g["impl"].split("-")[0]],
                  label=f"{g['impl']} (n^{g['exponent']:.2f})")
    ax.set_xlabel("joints n (synthetic chains)")
    ax.set_ylabel("ns per call (median)")
    ax.set_title("growth with n")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(chain_path, dpi=110)
    plt.close(fig)
    return out + [chain_path]


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return f"{x:,}"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def markdown_tables(records: list[dict]) -> str:
    """The generated part of docs/benchmarks.md: every table, from the records."""
    m = next(r for r in records if r.get("kind") == "machine")
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores; caches {m.get('caches')}; "
             f"{m['compiler']}; controllers and driver `{m['c_flags']}`; Pinocchio peer: "
             f"{m.get('peer', {}).get('build', 'not built')} "
             f"`{m.get('peer', {}).get('flags', '')}`; load average {m['loadavg_start']:.2f} "
             f"at the start, {m.get('loadavg_end', float('nan')):.2f} at the end.", ""]
    tim = [r for r in records if r.get("kind") == "timing"]
    impls = list(dict.fromkeys(r["impl"] for r in tim))
    robots = list(dict.fromkeys(r["robot"] for r in tim))
    lines += ["### Median ns per call", "",
              "| robot | n | " + " | ".join(impls) + " |",
              "|---|---|" + "---|" * len(impls)]
    for rb in robots:
        n = next(r["n"] for r in tim if r["robot"] == rb)
        lines.append(f"| {rb} | {n} | " + " | ".join(_fmt(_t(records, rb, i)) for i in impls)
                     + " |")
    lines += ["", "Min-max of the blocks (ns), repeats, non-zero statuses:", "",
              "| robot | impl | min | max | blocks | non-zero | flops/step | Gflop/s |",
              "|---|---|---|---|---|---|---|---|"]
    for r in tim:
        gf = r.get("flops_per_s")
        lines.append(f"| {r['robot']} | {r['impl']} | {_fmt(r['ns_per_call_min'])} | "
                     f"{_fmt(r['ns_per_call_max'])} | {r['repeats']} | {r['nonzero_status']} | "
                     f"{_fmt(r.get('flops'))} | {_fmt(None if gf is None else gf / 1e9)} |")
    gens = [r for r in records if r.get("kind") == "generation"]
    lines += ["", "### Generation and build (through the CLI; CPU = user + sys of the child)", "",
              "| robot | n | scheme | generate wall / CPU s | build wall / CPU s | C source | "
              ".text | RAM (state) | ROM table | ROM traj | flops/step | skipped |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in gens:
        gw = f"{_fmt(g.get('generate_wall_s'))} / {_fmt(g.get('generate_cpu_s'))}" \
            if "generate_wall_s" in g else "-"
        bw = f"{_fmt(g.get('build_wall_s'))} / {_fmt(g.get('build_cpu_s'))}" \
            if "build_wall_s" in g else "-"
        lines.append(f"| {g['robot']} | {g['n']} | {g['scheme']} | {gw} | {bw} | "
                     f"{_fmt(g.get('source_bytes'))} | {_fmt(g.get('text_bytes'))} | "
                     f"{_fmt(g.get('ram_bytes'))} | {_fmt(g.get('rom_table_bytes'))} | "
                     f"{_fmt(g.get('rom_trajectory_bytes'))} | {_fmt(g.get('step_flops'))} | "
                     f"{g.get('skipped') or ''} |")
    led = [g for g in gens if g.get("table_bytes_per_sample")]
    if led:
        lines += ["", f"### le-desired tables ({DESIRED_STORAGE} storage)", "",
                  "| robot | n | bytes / sample | bytes, whole trajectory | trajectory s | "
                  "bandwidth bound ns |", "|---|---|---|---|---|---|"]
        for g in led:
            lines.append(f"| {g['robot']} | {g['n']} | {_fmt(g['table_bytes_per_sample'])} | "
                         f"{_fmt(g['table_bytes_full_trajectory'])} | {g['full_trajectory_s']} | "
                         f"{_fmt(g.get('bandwidth_bound_ns'))} |")
    bw = next((r for r in records if r.get("kind") == "bandwidth"), None)
    if bw:
        lines += ["", f"Measured bandwidth over {bw['mbytes']} MB: stream read "
                      f"{bw['read_gb_per_s_median']:.2f} GB/s, memcpy "
                      f"{bw['copy_gb_per_s_median']:.2f} GB/s (bytes read a second)."]
    sto = [r for r in records if r.get("kind") == "storage"]
    if sto:
        lines += ["", "### le-desired table storage, Panda, "
                      f"{sto[0]['duration_s']:g} s at {sto[0]['rate']:g} Hz", "",
                  "| storage | k | lossless | samples | table bytes | bytes / control step | "
                  "step ns (median) | bandwidth bound ns | max torque deviation vs dense | "
                  "tracking: pos. RMS last s (rad) | force RMS (N) | diverged |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sto:
            tr = r.get("tracking", {})
            lines.append(f"| {r['storage']} | {r['decimation']} | {_fmt(r['lossless'])} | "
                         f"{_fmt(r['samples'])} | {_fmt(r['table_bytes'])} | "
                         f"{_fmt(r['bytes_per_control_step'])} | "
                         f"{_fmt(r.get('ns_per_call_median'))} | "
                         f"{_fmt(r.get('bandwidth_bound_ns'))} | "
                         f"{_fmt(r.get('torque_deviation_vs_dense'))} | "
                         f"{_fmt(tr.get('position_error_rms_last_s'))} | "
                         f"{_fmt(tr.get('force_error_rms'))} | "
                         f"{tr.get('error') or _fmt(tr.get('diverged'))} |")
    grw = [r for r in records if r.get("kind") == "growth"]
    if grw:
        lines += ["", "### Growth on the chains: t = a n^b (fits of log t on log n)", "",
                  "| impl | b (medians, all n) | b (medians, n >= 8) | b (min blocks) | "
                  "b (CasADi flops) | n timed |", "|---|---|---|---|---|---|"]
        for g in grw:
            lines.append(f"| {g['impl']} | {g['exponent']:.2f} | {_fmt(g['exponent_n_ge_8'])} | "
                         f"{_fmt(g.get('exponent_min_blocks'))} | "
                         f"{_fmt(g.get('exponent_flops'))} | {', '.join(map(str, g['n']))} |")
    cr = next((r for r in records if r.get("kind") == "crossover"), None)
    if cr:
        lines += ["", f"c-ne is faster than c-le-online from n = {_fmt(cr['ne_faster_from_n'])} "
                      f"(measured medians); the fitted power laws cross at n = "
                      f"{_fmt(cr['fitted_crossing_n'])}; c-ne needs fewer operations from n = "
                      f"{_fmt(cr.get('ne_fewer_flops_from_n'))}."]
    lines += ["", "### Targets (ratio <= 1 passes)", "",
              "| target | measured | limit | ratio | verdict |", "|---|---|---|---|---|"]
    for t in (r for r in records if r.get("kind") == "target"):
        verdict = "n/a" if t["pass"] is None else ("pass" if t["pass"] else "MISS")
        lines.append(f"| {t['what']} | {_fmt(t['value'])} | {t['sense']} {_fmt(t['limit'])} | "
                     f"{_fmt(t['ratio'])} | {verdict} |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- bench:begin (generated by `ahc bench`; do not edit) -->", "<!-- bench:end -->"


def write_markdown(records: list[dict], path: str | Path) -> Path:
    """Replace the generated block of `path` (between BEGIN and END), keeping the prose."""
    path = Path(path)
    text = path.read_text() if path.is_file() else f"# Benchmarks\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text += f"\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    path.write_text(head + BEGIN + "\n" + markdown_tables(records) + END + tail)
    return path


def rederive(records: list[dict]) -> list[dict]:
    """The measured records of a saved run with growth, crossover and targets recomputed."""
    kept = [r for r in records if r.get("kind") not in ("growth", "crossover", "target")]
    bw = next((r for r in kept if r.get("kind") == "bandwidth"), None)
    for r in kept:
        if bw is not None and r.get("kind") == "generation" and r.get("table_bytes_per_sample"):
            # the bound of streaming the table from memory at the measured memcpy bandwidth
            r["bandwidth_bound_ns"] = r["table_bytes_per_sample"] / bw["copy_gb_per_s_median"]
    return kept + growth(kept) + [crossover(kept)] + targets(kept) + targets(kept, "min")
