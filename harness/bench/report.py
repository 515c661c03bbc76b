"""The derived half of `ahc bench`: from the measured records (records.py) to the targets of
issue 11 as ratios (for the spec as shipped and for the paper's law, at both build profiles),
growth exponents and the ne/le-online crossover on the chains, the plots, and the generated
tables of docs/benchmarks.md. Pure functions of the records, so a saved run can be re-derived
without timing anything (`ahc bench --from-json`)."""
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


def _target(name: str, value: float | None, limit: float, sense: str, what: str,
            detail: str = "") -> dict:
    """ratio = value / limit for "<=" targets, limit / value for ">=" ones: <= 1 passes."""
    if value is None:
        return {"kind": "target", "target": name, "what": what, "value": None, "limit": limit,
                "sense": sense, "ratio": None, "pass": None, "detail": detail}
    ratio = value / limit if sense == "<=" else limit / value
    return {"kind": "target", "target": name, "what": what, "value": value, "limit": limit,
            "sense": sense, "ratio": ratio, "pass": bool(ratio <= 1.0), "detail": detail}


def _div(a, b):
    return None if a is None or b is None else a / b


# (config suffix, profile suffix) of the C implementations the targets are read from, and a label
VARIANTS = (("", "-native", "as shipped, native"), ("-paper", "-native", "paper's law, native"),
            ("", "", "as shipped, portable"), ("-paper", "", "paper's law, portable"))


def _chains(records: list[dict]) -> list[int]:
    return sorted({r["n"] for r in records if r.get("kind") == "timing"
                   and r["robot"].startswith("chain")})


def _paired(records: list[dict], robot: str, impl: str, peer_impl: str) -> dict | None:
    for r in records:
        if r.get("kind") == "paired" and (r["robot"], r["impl"], r["peer_impl"]) == \
                (robot, impl, peer_impl):
            return r
    return None


def _ratio(records: list[dict], stat: str, robot: str, impl: str, ref: str,
           inverse: bool = False) -> float | None:
    """impl / ref on one robot (inverse: ref / impl): of the medians or minima of their
    blocks, or (stat "paired") the median over the pairs of the ratio within each pair."""
    if stat != "paired":
        a, b = _t(records, robot, impl, stat), _t(records, robot, ref, stat)
        return _div(b, a) if inverse else _div(a, b)
    rec = _paired(records, robot, impl, ref)
    if rec is None:
        return None
    a, b = np.array(rec["ours"]), np.array(rec["peer"])
    return float(np.median(b / a if inverse else a / b))


def targets(records: list[dict], stat: str = "median") -> list[dict]:
    """The issue's targets from the medians (stat "min": from the fastest blocks, which
    contention on a loaded machine can only slow down; "paired": from the blocks paired with
    the peer's in one process, which share the machine's conditions; both reported beside the
    medians), for each configuration and build profile measured."""
    P = "panda"
    out = []
    for cfg, prof, label in VARIANTS:
        ne, leo = f"c-ne{cfg}{prof}", f"c-le-online{cfg}{prof}"
        led = None if stat == "paired" else _t(records, P, f"c-le-desired{cfg}{prof}", stat)
        ratios = [_ratio(records, stat, P, ne, "pinocchio-rnea"),
                  _ratio(records, stat, P, leo, "pinocchio-regressor"),
                  _ratio(records, stat, P, leo, "pinocchio-le-online", inverse=True)]
        if all(x is None for x in (*ratios, led)) and (not prof or stat == "paired"):
            continue                # the portable rows only where they were timed
        key = f"{cfg or '-builtin'}{prof or '-portable'}"
        out += [
            _target("ne-vs-rnea" + key, ratios[0], 0.5, "<=",
                    f"c-ne / pinocchio-rnea (Panda; {label})"),
            _target("le-online-vs-regressor" + key, ratios[1], 0.25, "<=",
                    f"c-le-online / pinocchio-regressor (Panda; {label})"),
            _target("le-online-vs-route" + key, ratios[2], 10.0, ">=",
                    f"pinocchio-le-online / c-le-online (Panda; {label})"),
        ]
        if stat != "paired":        # no Pinocchio counterpart to pair it with
            out.append(_target("le-desired-ns" + key, led, 150.0, "<=",
                               f"c-le-desired step, ns (Panda, {DESIRED_STORAGE} table in "
                               f"cache; {label})"))
        ns = _chains(records)
        rel = {n: _ratio(records, stat, f"chain{n}", ne, "pinocchio-rnea") for n in ns}
        rel = {n: v for n, v in rel.items() if v is not None}
        if rel:
            worst = max(rel, key=rel.get)
            out.append(_target("chains-ne-vs-rnea" + key, rel[worst], 0.5, "<=",
                               f"c-ne / pinocchio-rnea, the worst chain (n = {worst}; {label})",
                               detail="; ".join(f"n = {n}: {v:.2f}" for n, v in rel.items())))
    if stat != "median":
        for t in out:
            t.update(target=t["target"] + "@" + stat, what=t["what"] + f" [{stat} blocks]")
        return out
    gen = next((r for r in records if r.get("kind") == "generation" and r["robot"] == P
                and r.get("impl") == "c-ne" and r.get("ok")), None)
    out.append(_target("generate-build-panda", None if gen is None else
                       gen["generate_cpu_s"] + gen["build_cpu_s"], 5.0, "<=",
                       "generate-c + build of panda-plane (ne, as shipped, portable), CPU s "
                       "on one core"))
    worst = None
    for r in records:
        if r.get("kind") == "timing" and r["impl"].startswith("python-"):
            c = _t(records, r["robot"], "c-" + r["impl"][7:])
            if c:
                x = r["ns_per_call_median"] / c
                if worst is None or x < worst[0]:
                    worst = (x, r["robot"], r["impl"][7:])
    out.append(_target("python-vs-c", worst[0] if worst else None, 100.0, ">=",
                       "python / C step (as shipped, portable), the smallest over robots and "
                       "schemes" + (f" ({worst[1]} {worst[2]})" if worst else "")))
    return out


def crossover(records: list[dict], ne: str = "c-ne-native",
              leo: str = "c-le-online-native") -> dict:
    """The chain n from which `ne` is faster than `leo` (measured), and the n where their
    fitted power laws cross."""
    ns = _chains(records)
    measured = None
    for n in ns:
        a, b = _t(records, f"chain{n}", ne), _t(records, f"chain{n}", leo)
        if a is not None and b is not None and a < b:
            measured = n
            break
    g = {r["impl"]: r for r in growth(records)}
    fitted = None
    if ne in g and leo in g and g[ne]["exponent"] != g[leo]["exponent"]:
        a1, b1 = g[ne]["coefficient_ns"], g[ne]["exponent"]
        a2, b2 = g[leo]["coefficient_ns"], g[leo]["exponent"]
        fitted = float((a1 / a2) ** (1.0 / (b2 - b1)))
    fewer = None
    for n in ns:
        fa = next((r.get("flops") for r in records if r.get("kind") == "timing"
                   and r["robot"] == f"chain{n}" and r["impl"] == ne), None)
        fb = next((r.get("flops") for r in records if r.get("kind") == "timing"
                   and r["robot"] == f"chain{n}" and r["impl"] == leo), None)
        if fa and fb and fa < fb:
            fewer = n
            break
    return {"kind": "crossover", "ne": ne, "le_online": leo, "ne_faster_from_n": measured,
            "fitted_crossing_n": fitted, "ne_fewer_flops_from_n": fewer}


# --- output ---------------------------------------------------------------------------------------

def _shown(impl: str) -> bool:
    """The implementations of the bar chart and the wide table: the native C builds (the
    peer's flags), the peer, the Python reference; the portable ones are in the long table."""
    return impl.endswith("-native") or impl.startswith(("pinocchio-", "python-")) \
        or impl == "c-ne-ctypes"


def plot(records: list[dict], path: str | Path) -> list[Path]:
    """<path>: ns a call by robot and implementation; <stem>_chains<suffix>: t vs n (log-log)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tim = [r for r in records if r.get("kind") == "timing" and _shown(r["impl"])]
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
    ax.set_title("one control step (C native build, ctypes, Python) and the Pinocchio peers")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out = [path]
    chain_path = path.with_name(path.stem + "_chains" + path.suffix)
    fig, ax = plt.subplots(figsize=(7, 5))
    style = {"c": "o-", "pinocchio": "s:", "python": "^--"}
    for g in growth(records):
        if g["impl"].startswith("python-"):
            continue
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


def _reference(impl: str) -> str | None:
    """The Pinocchio implementation a C or Python scheme is compared with."""
    scheme = impl.split("-")[1] if not impl.startswith(("c-le", "python-le")) else \
        "-".join(impl.split("-")[1:3])
    return {"ne": "pinocchio-rnea", "le-online": "pinocchio-regressor"}.get(scheme)


def markdown_tables(records: list[dict]) -> str:
    """The generated part of docs/benchmarks.md: every table, from the records."""
    m = next(r for r in records if r.get("kind") == "machine")
    flags = m["c_flags"] if isinstance(m["c_flags"], dict) else {"portable": m["c_flags"]}
    peer = m.get("peer")
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores; caches {m.get('caches')}; "
             f"{m['compiler']}; controllers and driver: "
             + ", ".join(f"{k} `{v}`" for k, v in flags.items())
             + "; Pinocchio peer: "
             + (f"{peer['build']} `{peer['flags']}`" if peer else "absent")
             + f"; {m.get('valgrind') or 'no valgrind'}; load average "
             f"{m['loadavg_start']:.2f} at the start, {m.get('loadavg_end', float('nan')):.2f} "
             f"at the end.", ""]
    if m.get("peer_missing"):
        lines += [f"**The Pinocchio peer is absent from this run ({m['peer_missing']}): the "
                  f"pinocchio-* columns, the ratios to them and the targets that need them "
                  f"are empty (\"-\", \"n/a\").**", ""]
    tim = [r for r in records if r.get("kind") == "timing"]
    wide = list(dict.fromkeys(r["impl"] for r in tim if _shown(r["impl"])))
    robots = list(dict.fromkeys(r["robot"] for r in tim))
    lines += ["### Median ns per call (native builds, the peer, Python)", "",
              "| robot | n | " + " | ".join(wide) + " |",
              "|---|---|" + "---|" * len(wide)]
    for rb in robots:
        n = next(r["n"] for r in tim if r["robot"] == rb)
        lines.append(f"| {rb} | {n} | " + " | ".join(_fmt(_t(records, rb, i)) for i in wide)
                     + " |")
    lines += ["", "Every implementation: ns a call (median, min, max of the blocks), statuses, "
                  "flops a step (CasADi's count of the stages plus the C update and table "
                  "products), instructions a call (callgrind; native C builds and the peer "
                  "counted without AVX-512, see below), and the ratio of the median to the "
                  "Pinocchio implementation of the same quantity on the same robot (ne: rnea, "
                  "le-online: the regressor):", "",
              "| robot | impl | median | min | max | blocks | non-zero | flops/step | "
              "instructions | instructions / ns | ratio to Pinocchio |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in tim:
        ins = r.get("instructions")
        ref = _reference(r["impl"])
        ratio = _div(r["ns_per_call_median"], _t(records, r["robot"], ref)) if ref and \
            r["impl"].startswith("c-") else None
        lines.append(f"| {r['robot']} | {r['impl']} | {_fmt(r['ns_per_call_median'])} | "
                     f"{_fmt(r['ns_per_call_min'])} | {_fmt(r['ns_per_call_max'])} | "
                     f"{r['repeats']} | {r['nonzero_status']} | {_fmt(r.get('flops'))} | "
                     f"{_fmt(None if ins is None else round(ins))} | "
                     f"{_fmt(None if ins is None else ins / r['ns_per_call_median'])} | "
                     f"{_fmt(ratio)} |")
    pairs = [r for r in records if r.get("kind") == "paired"]
    if pairs:
        lines += ["", "### Paired: each C step and its Pinocchio counterpart, block by block "
                      "in one process", "",
                  "Alternating blocks of about the same length, the order swapped every pair, so "
                  "that each pair runs in the same conditions (the peer's `paired`); the ratio "
                  "is taken within each pair:", "",
                  "| robot | impl | peer | pairs | median ns (ours / peer) | ratio: median | "
                  "min | max | non-zero |", "|---|---|---|---|---|---|---|---|---|"]
        for r in pairs:
            lines.append(f"| {r['robot']} | {r['impl']} | {r['peer_impl']} | {r['pairs']} | "
                         f"{_fmt(r['ours_median'])} / {_fmt(r['peer_median'])} | "
                         f"{_fmt(r['ratio_median'])} | {_fmt(r['ratio_min'])} | "
                         f"{_fmt(r['ratio_max'])} | {r['nonzero_status']} |")
    gens = [r for r in records if r.get("kind") == "generation"]
    lines += ["", "### Generation and build (through the CLI; CPU = user + sys of the child)", "",
              "| robot | n | impl | generate wall / CPU s | build wall / CPU s | C source | "
              ".text | RAM (state) | ROM table | ROM traj | flops/step | skipped |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in gens:
        gw = f"{_fmt(g.get('generate_wall_s'))} / {_fmt(g.get('generate_cpu_s'))}" \
            if "generate_wall_s" in g else "-"
        bw = f"{_fmt(g.get('build_wall_s'))} / {_fmt(g.get('build_cpu_s'))}" \
            if "build_wall_s" in g else "-"
        lines.append(f"| {g['robot']} | {g['n']} | {g.get('impl', g['scheme'])} | {gw} | {bw} | "
                     f"{_fmt(g.get('source_bytes'))} | {_fmt(g.get('text_bytes'))} | "
                     f"{_fmt(g.get('ram_bytes'))} | {_fmt(g.get('rom_table_bytes'))} | "
                     f"{_fmt(g.get('rom_trajectory_bytes'))} | {_fmt(g.get('step_flops'))} | "
                     f"{g.get('skipped') or ''} |")
    led = [g for g in gens if g.get("table_bytes_per_sample") and g.get("impl", "").endswith(
        "le-desired-native")]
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
                      f"{bw['copy_gb_per_s_median']:.2f} GB/s (bytes read a second). A table "
                      f"that streams from memory costs at least its bytes a step over that "
                      f"(the bandwidth bound)."]
    sto = [r for r in records if r.get("kind") == "storage"]
    if sto:
        lines += ["", "### le-desired table storage, Panda, "
                      f"{sto[0]['duration_s']:g} s at {sto[0]['rate']:g} Hz "
                      f"({sto[0].get('profile', 'portable')} build, as shipped)", "",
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
                  "b (flops) | n timed |", "|---|---|---|---|---|---|"]
        for g in grw:
            lines.append(f"| {g['impl']} | {g['exponent']:.2f} | {_fmt(g['exponent_n_ge_8'])} | "
                         f"{_fmt(g.get('exponent_min_blocks'))} | "
                         f"{_fmt(g.get('exponent_flops'))} | {', '.join(map(str, g['n']))} |")
    cr = next((r for r in records if r.get("kind") == "crossover"), None)
    if cr and cr.get("ne"):
        lines += ["", f"{cr['ne']} is faster than {cr['le_online']} from n = "
                      f"{_fmt(cr['ne_faster_from_n'])} (measured medians); the fitted power laws "
                      f"cross at n = {_fmt(cr['fitted_crossing_n'])}; {cr['ne']} needs fewer "
                      f"operations from n = {_fmt(cr.get('ne_fewer_flops_from_n'))}."]
    lines += ["", "### Targets (ratio <= 1 passes)", "",
              "| target | measured | limit | ratio | verdict |", "|---|---|---|---|---|"]
    for t in (r for r in records if r.get("kind") == "target"):
        verdict = "n/a" if t["pass"] is None else ("pass" if t["pass"] else "MISS")
        lines.append(f"| {t['what']} | {_fmt(t['value'])} | {t['sense']} {_fmt(t['limit'])} | "
                     f"{_fmt(t['ratio'])} | {verdict} |")
    details = [t for t in records if t.get("kind") == "target" and t.get("detail")]
    if details:
        lines += ["", "Chains, c-ne / pinocchio-rnea by n:", ""]
        lines += [f"- {t['what']}: {t['detail']}" for t in details]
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
    return (kept + growth(kept) + [crossover(kept)] + targets(kept) + targets(kept, "min")
            + targets(kept, "paired"))
