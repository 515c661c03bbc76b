"""Configurations that ship but that no committed example covers, each through generate -> build
-> `ahc verify` (issue 13 item 7): shared estimates (all three schemes), r = 2 constraints, sphere
and cylinder surfaces, continuous and prismatic joints (tests/data/slider3.urdf), sparse and
float32 tables, decimated tables. Plus the float32 tolerance of verify (issue 12 item 10): the C
step with a float32 table is the reference step fed the float32-rounded table (to 1e-9), and the
float32 tolerance still catches a table read one sample late.

Small robots (planar2, planar3, slider3) and short runs keep this cheap: a 0.3 s trajectory
(the ramp shortened to 0.1 s so the samples move), 100 random inputs a function, 60 random
states for the step, a 0.1 s closed loop. Specs are written as TOML into tmp dirs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from codegen import spec as spec_mod
from codegen.emit import generate_c
from codegen.model import build as build_model
from harness.compiled import verify
from harness.compiled.build import cached_build
from harness.compiled.cload import CController
from harness.compiled.generate import sample_desired
from harness.oracle import controllers

SLIDER3 = Path(__file__).parent / "data" / "slider3.urdf"

# Contact points at nominal_q (Pinocchio/CasADi forward kinematics, 4 decimals are within the
# spec's 1 cm surface check; Omega puts the desired states exactly on the surface).
ROBOTS = {
    "planar2": {"urdf": "planar2", "frame": "tip", "nominal_q": [0.5, -1.2],
                "p0": [0.7447, 0.0, 0.0180]},
    "planar3": {"urdf": "planar3", "frame": "tip", "nominal_q": [0.5, -1.0, -0.6],
                "p0": [0.9259, 0.0, 0.2194]},
    "slider3": {"urdf": str(SLIDER3), "frame": "tip", "nominal_q": [0.5, 0.1, -1.0],
                "p0": [0.8337, 0.0, -0.1157]},
}


def plane(p0, normal=(0.0, 0.0, 1.0)) -> dict:
    return {"type": "plane", "point": list(p0), "normal": list(normal)}


def sphere(p0, radius=0.3) -> dict:          # p0 on top of it
    return {"type": "sphere", "center": [p0[0], p0[1], p0[2] - radius], "radius": radius}


def cylinder(p0, radius=0.25) -> dict:       # axis along y (normal to the arm's plane)
    return {"type": "cylinder", "point": [p0[0], p0[1], p0[2] - radius],
            "axis": [0.0, 1.0, 0.0], "radius": radius}


def corner(p0) -> list:                      # r = 2: the tip held at a point, m = n - 2
    return [plane(p0), plane(p0, (1.0, 0.0, 0.0))]


# id -> (robot, constraints(p0), controller fields, table fields, what the manifest must say)
CONFIGS = {
    "planar3-shared-le-online": ("planar3", lambda p: [plane(p)],
                                 {"scheme": "le-online", "estimates": "shared"}, {}, {}),
    "slider3-ne": ("slider3", lambda p: [plane(p)], {"scheme": "ne"}, {}, {}),
    "slider3-shared-ne": ("slider3", lambda p: [plane(p)],
                          {"scheme": "ne", "estimates": "shared"}, {}, {}),
    "planar3-r2-ne": ("planar3", corner, {"scheme": "ne"}, {}, {}),
    "planar3-r2-le-desired-sparse": ("planar3", corner, {"scheme": "le-desired"},
                                     {"storage": "sparse"}, {"storage": "sparse"}),
    "planar2-sphere-le-online": ("planar2", lambda p: [sphere(p)], {"scheme": "le-online"},
                                 {}, {}),
    "planar3-cylinder-le-desired-shared": ("planar3", lambda p: [cylinder(p)],
                                           {"scheme": "le-desired", "estimates": "shared"},
                                           {}, {"storage": "dense"}),
    "planar3-float32": ("planar3", lambda p: [plane(p)], {"scheme": "le-desired"},
                        {"storage": "float32"}, {"storage": "float32"}),
    "planar3-float32-decimated": ("planar3", lambda p: [plane(p)], {"scheme": "le-desired"},
                                  {"storage": "float32", "decimation": 4},
                                  {"storage": "float32", "decimation": 4}),
    "planar2-sparse-decimated": ("planar2", lambda p: [plane(p)], {"scheme": "le-desired"},
                                 {"storage": "sparse", "decimation": 3},
                                 {"storage": "sparse", "decimation": 3}),
    # build.profile = "native" (-O3 -march=native -ffp-contract=fast), with the composite term
    "planar3-native-ne": ("planar3", lambda p: [plane(p)], {"scheme": "ne"}, {}, {},
                          {"build": {"profile": "native"}, "gains": {"gamma_f": 0.1}}),
    "planar3-native-le-online": ("planar3", lambda p: [plane(p)], {"scheme": "le-online"}, {},
                                 {}, {"build": {"profile": "native"},
                                      "gains": {"gamma_f": 0.1}}),
    "planar3-native-le-desired": ("planar3", lambda p: [plane(p)], {"scheme": "le-desired"},
                                  {"storage": "sparse"}, {"storage": "sparse"},
                                  {"build": {"profile": "native"}, "gains": {"gamma_f": 0.1}}),
}


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _table(header: str, fields: dict) -> str:
    return "\n".join([header] + [f"{k} = {_toml_value(v)}" for k, v in fields.items()]) + "\n"


def spec_text(config: str) -> str:
    robot, constraints, controller, table, _, *more = CONFIGS[config]
    extra = more[0] if more else {}
    rb = ROBOTS[robot]
    cons = constraints(rb["p0"])
    parts = [f'name = "{config.replace("-", "_")}"\n',
             _table("[robot]", {k: rb[k] for k in ("urdf", "frame", "nominal_q")})]
    parts += [_table("[[constraint]]" if len(cons) > 1 else "[constraint]", c) for c in cons]
    parts += [_table("[controller]", {"theta0": 0.5, **controller}),
              # planar3-line's gains: the sampled loops are stable with them
              _table("[gains]", {"K_p": 50.0, "K_v": 10.0, "Gamma": 0.1, "sigma_j": 0.1,
                                 **extra.get("gains", {})}),
              _table("[trajectory]", {"amplitude": 0.1, "frequency": 0.5, "duration": 0.3,
                                      "ramp": 0.1}),
              _table("[plant]", {"payload_mass": 0.5, "mass_scale": 1.2})]
    if table:
        parts.append(_table("[table]", table))
    if "build" in extra:
        parts.append(_table("[build]", extra["build"]))
    return "\n".join(parts)


@pytest.fixture(scope="module")
def make(tmp_path_factory):
    """config -> Built (generated into a tmp dir, compiled with harness.build.cached_build)."""
    root = tmp_path_factory.mktemp("configs")
    cache = tmp_path_factory.getbasetemp().parent / "ahc-builds"
    done = {}

    def get(config: str):
        if config not in done:
            path = root / f"{config}.toml"
            path.write_text(spec_text(config))
            model = build_model(spec_mod.load(path))
            out = generate_c(model, root / config, sample_desired(model))
            done[config] = (model, cached_build(out, cache))
        return done[config]
    return get


@pytest.mark.parametrize("config", list(CONFIGS))
def test_generate_build_verify(make, config):
    model, b = make(config)
    man = verify.read_manifest(b.directory)
    robot, constraints, controller, _, table, *more = CONFIGS[config]
    # the configuration under test is the one generated (not a default that slipped through)
    r = len(constraints(ROBOTS[robot]["p0"]))
    shared = controller.get("estimates") == "shared"
    assert man["scheme"] == controller["scheme"] and man["estimates"] == \
        ("shared" if shared else "split")
    assert man["dimensions"]["nc"] == r and man["dimensions"]["nm"] == model.n - r
    assert man["dimensions"]["np"] == (1 if shared else 2) * man["dimensions"]["p"]
    assert man["spec"]["constraint"] == (constraints(ROBOTS[robot]["p0"]) if r > 1 else
                                         constraints(ROBOTS[robot]["p0"])[0])
    for key, value in table.items():
        assert man["table"][key] == value, key
    if robot == "slider3":
        assert model.robot.kinds == ["revolute", "prismatic", "revolute"]
        assert model.robot.continuous == [True, False, False]
    if table.get("storage") == "float32":
        assert "typedef float" in (b.directory / f"{man['name']}_traj.h").read_text()
    profile = (more[0] if more else {}).get("build", {}).get("profile", "portable")
    assert man["build"]["profile"] == profile
    if profile == "native":                 # the generated build files carry the flags too
        assert "-march=native -ffp-contract=fast" in (b.directory / "Makefile").read_text()
        assert "-march=native" in (b.directory / "CMakeLists.txt").read_text()

    checks = verify.verify(b.directory, samples=100, step_samples=60, loop_duration=0.1,
                           seed=3, build_dir=b.shared.parent)
    for c in checks:
        print(c.line())
    assert all(c.ok for c in checks), "\n".join(c.line() for c in checks if not c.ok)
    loop = next(c for c in checks if c.name == "closed loop q")
    assert loop.samples == 100          # the whole 0.1 s ran: nothing stopped early


# --- float32 tables: what the relaxed tolerance hides, and what it still catches ---------------

class _Float32Table(controllers.Controller):
    """The reference controller with its le-desired table row [Yd; Ed] rounded to float32 before
    use (and before interpolation), as the generated table stores it."""

    def regressor(self, t, q, dq, sig):
        def table_row(u):
            qd, dqd, ddqd = self.desired_state(u)
            Y, E = self.ref.regressor(qd, dqd, dqd, ddqd), self.ref.E(qd)
            return (Y.astype(np.float32).astype(float), E.astype(np.float32).astype(float))
        return table_row(t) if self._stored is None else self._stored("row", table_row, t)


@pytest.mark.parametrize("config", ["planar3-float32", "planar3-float32-decimated"])
def test_float32_step_is_the_reference_on_the_rounded_table(make, config, monkeypatch):
    """Against the plain reference the float32 C step is off by the table's rounding (above the
    double tolerance 1e-9, below verify's float32 tolerance); against the reference fed the
    float32-rounded table it agrees to 1e-9 (the double tolerance): so the relaxed tolerance
    hides the rounding and nothing else."""
    _, b = make(config)
    s = verify.Setup(b.directory, b.shared.parent)
    plain = {c.name: c.error for c in verify.check_step(s, np.random.default_rng(5), 60)}
    assert verify.TOL_STEP < plain["step tau"] <= verify.step_tolerance(s.spec)
    monkeypatch.setattr(verify, "make_controller", lambda *a: _Float32Table(*a))
    rounded = {c.name: c.error for c in verify.check_step(s, np.random.default_rng(5), 60)}
    assert rounded["step tau"] < 1e-9 and rounded["step theta_next"] < 1e-9, rounded
    assert rounded["step theta increment"] < 1e-9, rounded


def test_float32_tolerance_catches_a_table_read_one_sample_late(make, monkeypatch):
    """A real bug, the table row of sample k + 1 used at step k, moves tau by about 5e-3
    relative on planar3: far above the float32 tolerance (9.5e-7)."""
    _, b = make("planar3-float32")
    s = verify.Setup(b.directory, b.shared.parent)
    seek = CController.seek
    monkeypatch.setattr(CController, "seek", lambda self, k: seek(self, k + 1))
    checks = {c.name: c for c in verify.check_step(s, np.random.default_rng(5), 20)}
    assert not checks["step tau"].ok and not checks["step theta increment"].ok
    assert checks["step tau"].error > 100 * verify.step_tolerance(s.spec)
