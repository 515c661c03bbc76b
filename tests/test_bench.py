"""`ahc bench` smoke test: one small robot (planar2, all three schemes, the spec as shipped and
the paper's law), no C++ peer, about 30 s.

Checks the JSON schema of the records, that the timing driver ran every state through NAME_step
with status 0 (and that it does count a bad status: the same states moved off the constraint
must all fail), the callgrind counts, that the report says the peer is absent, and that the
Markdown writer keeps the prose around its generated block. No timed assertions: the machines
are noisy.
"""
from __future__ import annotations

import argparse
import json
import subprocess

import numpy as np
import pytest

from codegen.errors import SpecError
from harness.bench import cases
from harness.bench import report as bench_report
from harness.bench import run as bench

TIMING_KEYS = {"robot": str, "n": int, "impl": str, "ns_per_call_median": float,
               "ns_per_call_min": float, "ns_per_call_max": float, "repeats": int}
C_IMPLS = {f"c-{s}{c}" for s in ("ne", "le-online", "le-desired") for c in ("", "-paper")}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    args = p.parse_args(["--quick", "--robots", "planar2", "--peer", "none", "--repeats", "1",
                         "--work", str(tmp / "work"), "--json", str(tmp / "b.json")])
    assert bench.command(args) == 0
    return tmp, json.loads((tmp / "b.json").read_text())


def test_json_schema(run):
    _, recs = run
    assert all("kind" in r for r in recs)
    machine = [r for r in recs if r["kind"] == "machine"]
    assert len(machine) == 1
    assert machine[0]["cpu"] and "gcc" in machine[0]["compiler"].lower()
    assert "-O2" in machine[0]["c_flags"]["portable"]
    assert "-march=native" in machine[0]["c_flags"]["native"]
    assert machine[0]["peer_missing"] == "--peer none"
    timing = [r for r in recs if r["kind"] == "timing"]
    impls = {r["impl"] for r in timing}
    assert impls == C_IMPLS | {"c-ne-ctypes", "python-ne", "python-le-online",
                               "python-le-desired"}
    for r in timing:
        for key, typ in TIMING_KEYS.items():
            assert isinstance(r[key], typ), (r["impl"], key)
        assert r["robot"] == "planar2" and r["n"] == 2
        assert 0 < r["ns_per_call_min"] <= r["ns_per_call_median"] <= r["ns_per_call_max"]
        # 2 rounds x 1 block
        assert r["repeats"] == bench.QUICK.rounds
    gens = [r for r in recs if r["kind"] == "generation"]
    assert {g["scheme"] for g in gens} == set(bench.SCHEMES) and all(g["ok"] for g in gens)
    assert {g["config"] for g in gens} == {"builtin", "paper"}
    for r in timing:
        if r["impl"].startswith("c-") and r["impl"] != "c-ne-ctypes":
            # callgrind: a step is thousands of instructions, not zero, not millions
            assert 100 < r["instructions"] < 1e6, r["impl"]
    for g in gens:
        assert g["generate_cpu_s"] > 0 and g["build_cpu_s"] > 0 and g["source_bytes"] > 0
        assert g["step_flops"] > 0 and g["ram_bytes"] > 0
    led = next(g for g in gens if g["scheme"] == "le-desired")
    assert led["table"]["storage"] == bench_report.DESIRED_STORAGE and led["table_bytes_per_sample"] > 0
    assert {t["target"] for t in recs if t["kind"] == "target"} >= {
        f"{t}-{c}-native" for t in ("ne-vs-rnea", "le-online-vs-regressor", "le-desired-ns")
        for c in ("builtin", "paper")} | {"python-vs-c", "generate-build-panda"}
    bw = next(r for r in recs if r["kind"] == "bandwidth")
    assert bw["copy_gb_per_s_median"] > 0


def test_every_step_returned_zero(run):
    _, recs = run
    checks = {r["impl"]: r for r in recs if r["kind"] == "check"}
    assert set(checks) == C_IMPLS
    for c in checks.values():
        assert c["nonzero"] == 0 and c["statuses"]["0"] == c["steps"] == bench.QUICK.states
    for r in recs:
        if r["kind"] == "timing":
            assert r["nonzero_status"] == 0, r["impl"]


def test_driver_counts_bad_statuses(run):
    """The check is not vacuous: states 0.05 rad off the constraint (|phi| above phi_tol for
    planar2) make every step fail with the constraint status."""
    tmp, _ = run
    case = cases.load_case("planar2", tmp / "work")
    states = cases.make_states(case, 32, seed=3)
    states["q"] = states["q"] + 0.05
    path = tmp / "off.bin"
    cases.write_states(path, states, walk=False)
    driver = tmp / "work" / "gen" / f"{case.spec.name}_ne" / "build" / "bench_driver"
    out = json.loads(subprocess.run([str(driver), "check", str(path)], capture_output=True,
                                    text=True, check=True).stdout)
    assert out["nonzero"] == 32 and out["statuses"]["-4"] == 32
    timed = json.loads(subprocess.run([str(driver), "time", str(path), "2", "1"],
                                      capture_output=True, text=True, check=True).stdout)
    assert timed["nonzero"] > 0 and len(timed["blocks"]) == 2


def test_states_on_constraint(run):
    tmp, _ = run
    case = cases.load_case("planar2", tmp / "work")
    states = cases.make_states(case, 16, seed=1)
    ref = cases.reference_of(case.model)
    assert max(abs(ref.phi(q)).max() for q in states["q"]) < 1e-10
    # dq tangent: Phi(q) dq = 0
    assert max(abs(ref.Phi(q) @ dq).max() for q, dq in zip(states["q"], states["dq"])) < 1e-10
    assert np.all(np.isfinite(states["ddqr"]))


def test_markdown_keeps_prose(run, tmp_path):
    _, recs = run
    md = tmp_path / "b.md"
    md.write_text(f"# B\n\nprose before\n\n{bench_report.BEGIN}\nold\n{bench_report.END}\n\nprose after\n")
    bench_report.write_markdown(recs, md)
    text = md.read_text()
    assert "prose before" in text and "prose after" in text and "old" not in text
    assert "| planar2 | 2 |" in text and "### Targets" in text
    assert "The Pinocchio peer is absent from this run (--peer none)" in text


def test_temporary_work_directory_is_removed(tmp_path, monkeypatch):
    """Without --work the bench works in a temporary directory (a whole run leaves about 4 GB
    there) and removes it, also when the run fails; an unknown robot is refused before."""
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    seen = []

    def failing_run(robots, st, work, *rest):
        (work / "gen").mkdir()
        seen.append(work)
        raise RuntimeError("the run failed")

    monkeypatch.setattr(bench, "run", failing_run)
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    with pytest.raises(RuntimeError, match="the run failed"):
        bench.command(p.parse_args(["--robots", "planar2", "--peer", "none"]))
    assert seen and not seen[0].exists() and not list(tmp_path.glob("ahc-bench-*"))
    with pytest.raises(SpecError, match="'no-such-robot' is not one of"):
        bench.command(p.parse_args(["--robots", "planar2,no-such-robot", "--peer", "none"]))
    assert len(seen) == 1 and not list(tmp_path.glob("ahc-bench-*"))


def test_timing_plugin_runs_the_step(run):
    """driver.c as the peer's plugin (-DAHC_PLUGIN): its blocks run NAME_step as the driver's
    `time` does, and count bad statuses the same way (states off the constraint)."""
    import ctypes
    from harness.bench import driver
    from harness.compiled import build as cbuild
    tmp, _ = run
    case = cases.load_case("planar2", tmp / "work")
    name = f"{case.spec.name}_ne"
    d = tmp / "work" / "gen" / name
    plugin = driver.compile_plugin(name, d, d / "build", tuple(cbuild.flags_of("portable")))
    lib = ctypes.CDLL(str(plugin))
    lib.ahc_plugin_block.restype = ctypes.c_double
    lib.ahc_plugin_block.argtypes = [ctypes.c_long]
    lib.ahc_plugin_nonzero.restype = ctypes.c_long
    lib.ahc_plugin_checksum.restype = ctypes.c_double
    states = cases.make_states(case, 32, seed=3)
    good = tmp / "plugin-good.bin"
    cases.write_states(good, states, walk=False)
    assert lib.ahc_plugin_open(str(good).encode()) == 0
    assert lib.ahc_plugin_block(64) > 0 and lib.ahc_plugin_nonzero() == 0
    assert np.isfinite(lib.ahc_plugin_checksum()) and lib.ahc_plugin_checksum() != 0.0
    states["q"] = states["q"] + 0.05
    off = tmp / "plugin-off.bin"
    cases.write_states(off, states, walk=False)
    assert lib.ahc_plugin_open(str(off).encode()) == 0
    assert lib.ahc_plugin_block(32) > 0 and lib.ahc_plugin_nonzero() == 32


def test_paired_targets_are_ratios_within_pairs():
    """The [paired] targets take the median over the pairs of the ratio within each pair (the
    route's inverted), not the ratio of the medians; the worst chain is the largest ratio."""
    from harness.bench.records import paired_record

    def pr(robot, n, impl, peer_impl, ours, peer):
        return paired_record(robot, n, impl, {"impl": peer_impl, "nonzero": 0, "ours": ours,
                                              "peer": peer})

    recs = [{"kind": "timing", "robot": f"chain{n}", "n": n, "impl": "c-ne-paper-native",
             "ns_per_call_median": 1.0, "ns_per_call_min": 1.0} for n in (2, 4)]
    recs += [pr("panda", 7, "c-ne-paper-native", "pinocchio-rnea", [1, 3, 10], [4, 4, 40]),
             pr("panda", 7, "c-le-online-paper-native", "pinocchio-le-online", [1, 2, 4],
                [20, 10, 60]),
             pr("chain2", 2, "c-ne-paper-native", "pinocchio-rnea", [1, 1, 1], [2, 2, 2]),
             pr("chain4", 4, "c-ne-paper-native", "pinocchio-rnea", [3, 3, 3], [4, 4, 4])]
    assert recs[2]["ratio_median"] == 0.25 and recs[2]["pairs"] == 3    # medians: 3 / 4
    got = {t["target"]: t for t in bench_report.targets(recs, "paired")}
    ne = got["ne-vs-rnea-paper-native@paired"]
    assert ne["value"] == 0.25 and ne["pass"] and ne["what"].endswith("[paired blocks]")
    assert got["le-online-vs-route-paper-native@paired"]["value"] == 15.0     # medians: 10
    assert got["le-online-vs-regressor-paper-native@paired"]["value"] is None
    chain = got["chains-ne-vs-rnea-paper-native@paired"]
    assert chain["value"] == 0.75 and "n = 4" in chain["what"]
    assert not any(k.startswith("le-desired") for k in got)
    assert not any("builtin" in k or "portable" in k for k in got)   # nothing paired there


def test_walk_states_follow_the_table(run):
    """A walk of the embedded table (ref = NULL) reads sample i at call i, from 0 again where
    the table ends: the walk's states are at those samples' times."""
    tmp, _ = run
    case = cases.load_case("planar2", tmp / "work")
    rate = case.spec["controller.rate"]
    t = cases.walk_times(case, 7, 2.0 / rate)              # a table of 3 samples
    assert np.allclose(t * rate, [0, 1, 2, 0, 1, 2, 0])
    states = cases.make_states(case, 7, times=t)
    assert np.array_equal(states["t"], t)
    ref = cases.reference_of(case.model)
    assert max(abs(ref.phi(q)).max() for q in states["q"]) < 1e-10


def test_stage_forms_study_counts_both_forms(tmp_path):
    """harness.bench.stage_forms (docs/benchmarks.md "Stop 28") on planar3: the torque stage
    without W theta (the inward pass only) is smaller than it is now (the first stage need not
    be: a planar W has so few nonzeros that handing them over costs more than its products),
    and the fused stage is counted both ways; the kernels compile and run (valgrind)."""
    from harness.bench import stage_forms
    r = stage_forms.measure("planar3", tmp_path)
    assert r["n"] == 3 and r["kernel"][1] < r["now"][1] and r["kernel"][0] > 0
    assert min(r["fused"]) > 0
    if r["kernels"] is not None:
        assert all(k > 0 for k in r["kernels"])
