"""harness.trajectory: q2d(t) and its analytic derivatives, q1d = Omega(q2d), f_d(t), the
surface-path stroke and the pre-run check. Oracles: finite differences, the constraint, the
geometry of the stroke."""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from codegen import spec
from codegen.errors import SpecError
from harness.oracle.reference import Reference
from harness.oracle.trajectory import GOLDEN, Trajectory, check_trajectory, smoothstep


@functools.lru_cache(maxsize=None)
def ref_of(name: str) -> Reference:
    return Reference.from_spec(spec.load(name))


def traj_of(name: str, *overrides: str) -> tuple[spec.Spec, Reference, Trajectory]:
    s = spec.load(name)
    s = s.with_overrides(list(overrides)) if overrides else s
    ref = ref_of(name)
    return s, ref, Trajectory(s, ref)


PATH = ('trajectory.kind="surface-path"', "trajectory.amplitude=0.08", "trajectory.frequency=0.4")
CASES = [("planar3-line",), ("panda-plane",), ("planar3-line",) + PATH,
         ("panda-plane",) + PATH, ("panda-sphere",) + PATH]


def test_smoothstep_is_C3_with_zero_ends():
    T, eps = 0.8, 1e-6
    for t in (0.1, 0.4, 0.7):
        d, dp, dm = smoothstep(t, T), smoothstep(t + eps, T), smoothstep(t - eps, T)
        assert np.allclose((dp[:3] - dm[:3]) / (2 * eps), d[1:], rtol=1e-6, atol=1e-6)
    # continuous up to the third derivative at both ends: s''' ~ 840 x / T^3 near 0
    assert np.array_equal(smoothstep(0.0, T), np.zeros(4))
    assert np.all(np.abs(smoothstep(1e-9, T)) < [1e-30, 1e-20, 1e-12, 1e-5])
    assert np.all(np.abs(smoothstep(T - 1e-9, T) - [1, 0, 0, 0]) < [1e-15, 1e-20, 1e-12, 1e-5])
    assert np.allclose(smoothstep(5.0, T), [1, 0, 0, 0]) and np.allclose(smoothstep(1.0, 0.0), [1, 0, 0, 0])


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(x.split("=")[-1] for x in c))
def test_derivatives_match_finite_differences(case):
    _, _, tr = traj_of(*case)
    eps = 1e-5
    for t in (0.35, 0.9, 2.7, 6.1):          # inside the fade-in and after it
        d, dp, dm = tr.derivatives(t), tr.derivatives(t + eps), tr.derivatives(t - eps)
        fd = (dp[:3] - dm[:3]) / (2 * eps)
        scale = np.abs(d[1:]).max() + 1e-3
        assert np.abs(fd - d[1:]).max() < 1e-6 * scale
        assert np.array_equal(tr.q2d(t), d[0]) and np.array_equal(tr.dddq2d(t), d[3])


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(x.split("=")[-1] for x in c))
def test_many_times_at_once_equal_one_at_a_time(case):
    """generate-c samples a whole trajectory in one call: the same numbers, bit for bit, as a
    call a sample (the closed loops), inside the fade-in, at its end and after it."""
    _, _, tr = traj_of(*case, 'force.desired={kind="ramp", start=2.0, end=12.0, time=1.0}')
    t = np.concatenate([np.arange(0.0, 3.0, 0.0137), [tr.ramp, 10.0]])
    d, f = tr.derivatives(t), tr.force_d(t)
    assert d.shape == (t.size, 4, tr.ref.m) and f.shape == (t.size, tr.ref.r)
    assert np.array_equal(d, np.array([tr.derivatives(tk) for tk in t]))
    assert np.array_equal(f, np.array([tr.force_d(tk) for tk in t]))


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(x.split("=")[-1] for x in c))
def test_starts_at_rest_at_nominal_and_stays_on_the_constraint(case):
    s, ref, tr = traj_of(*case)
    d0 = tr.desired(0.0)
    q_nom = ref.complete(ref.q_nominal[ref.ind], np.zeros(ref.m), None, ref.q_nominal[ref.dep])[0]
    assert np.allclose(d0["q"], q_nom, atol=1e-10)
    assert np.allclose(d0["dq"], 0, atol=1e-14) and np.allclose(d0["ddq"], 0, atol=1e-14)
    assert np.allclose(tr.dddq2d(0.0), 0, atol=1e-14)
    for t in np.linspace(0.0, 5.0, 11):
        d = tr.desired(t)
        q, dq, ddq = d["q"], d["dq"], d["ddq"]
        assert np.array_equal(q[ref.ind], d["q2"])
        assert np.max(np.abs(ref.phi(q))) < 1e-11
        assert np.max(np.abs(ref.Phi(q) @ dq)) < 1e-11
        assert np.max(np.abs(ref.Phi(q) @ ddq + ref.dPhi_dq_times(q, dq))) < 1e-9


def test_sinusoids_bounded_distinct_frequencies_and_per_joint_values():
    s, ref, tr = traj_of("panda-plane")           # scalar amplitude, default frequency
    H = s["trajectory.harmonics"]
    f = tr.omega_ / (2 * np.pi)
    assert f.shape == (ref.m, H)
    assert np.allclose(f[:, 1] / f[:, 0], GOLDEN)
    gaps = np.diff(np.sort(f.ravel()))
    assert gaps.min() > 1e-3                      # all 2 m frequencies distinct
    ts = np.linspace(0, 10, 2001)
    dev = np.array([tr.q2d(t) - tr.center for t in ts])
    assert np.abs(dev).max() <= 0.15 + 1e-12 and np.abs(dev).max() > 0.1
    _, ref3, tr3 = traj_of("planar3-line", "trajectory.amplitude=[0.1, 0.3]",
                           "trajectory.frequency=[0.2, 0.7]", "trajectory.harmonics=3")
    assert np.allclose(tr3.omega_[:, 0] / (2 * np.pi), [0.2, 0.7])
    assert np.allclose(tr3.amp.sum(1), [0.1, 0.3]) and tr3.amp.shape == (2, 3)
    with pytest.raises(SpecError, match="trajectory.amplitude"):
        traj_of("planar3-line", "trajectory.amplitude=[0.1, 0.2, 0.3]")


def test_force_profiles():
    _, _, tr = traj_of("planar3-line")
    assert np.array_equal(tr.force_d(3.0), [10.0])
    _, _, tr = traj_of("planar3-line", 'force.desired={kind="ramp", start=2.0, end=12.0, time=4.0}')
    assert np.allclose([tr.force_d(t)[0] for t in (-1, 0, 1, 4, 9)], [2, 2, 4.5, 12, 12])
    _, _, tr = traj_of("planar3-line",
                       'force.desired={kind="sinusoid", mean=10.0, amplitude=2.0, frequency=0.5}')
    assert np.allclose([tr.force_d(t)[0] for t in (0.0, 0.5, 1.0, 1.5)], [10, 12, 10, 8])
    assert tr.desired(0.5)["force"].shape == (1,)


@pytest.mark.parametrize("name", ["planar3-line", "panda-plane", "panda-sphere"])
def test_surface_path_is_a_straight_stroke_on_the_surface(name):
    """The contact point moves along the tangent direction (on a plane: the straight line, to
    1e-9 m; on a sphere: in the plane of the normal and the direction), out to the half-length."""
    _, ref, tr = traj_of(name, *PATH)
    p0, d = tr.path_point, tr.path_dir
    n0 = ref.normals(ref.complete(ref.q_nominal[ref.ind], np.zeros(ref.m), None,
                                  ref.q_nominal[ref.dep])[0])[0]
    assert abs(d @ n0) < 1e-12
    side = np.cross(n0, d)
    u = []
    for t in np.linspace(0, 6, 241):
        p = ref.h(tr.desired(t)["q"])
        assert abs((p - p0) @ side) < 1e-9
        if ref.surfaces[0].type == "plane":
            assert abs((p - p0) @ n0) < 1e-11
        u.append((p - p0) @ d)
    reach = [(tr.on_surface(p0 + a * d) - p0) @ d for a in (0.08, -0.08)]   # < 0.08 on a sphere
    assert max(u) == pytest.approx(reach[0], rel=1e-3) and min(u) == pytest.approx(reach[1], rel=1e-3)
    with pytest.raises(SpecError, match="trajectory.path: the direction is"):
        traj_of(name, *PATH, "trajectory.path=[0.0, 0.0, 1.0]")
    with pytest.raises(SpecError, match="trajectory.path: must not be the zero vector"):
        traj_of(name, *PATH, "trajectory.path=[0.0, 0.0, 0.0]")


def test_check_trajectory_accepts_builtins_and_rejects_limits_and_conditioning():
    for name in ("planar3-line", "panda-plane"):
        s, ref, tr = traj_of(name)
        check_trajectory(s, ref, tr)
    s, ref, tr = traj_of("planar3-line")
    j = ref.ind[0]
    upper = ref.robot.upper.copy()
    upper[j] = ref.q_nominal[j] + 0.15            # amplitude 0.2 crosses it
    tight = dataclasses.replace(ref.robot, upper=upper)
    ref_t = Reference(tight, ref.surfaces, ref.dep, ref.ind)
    ref_t.q_nominal = ref.q_nominal
    with pytest.raises(SpecError, match=f"trajectory.amplitude.*{ref.robot.joint_names[j]}"):
        check_trajectory(s, ref_t, Trajectory(s, ref_t))
    small = s.with_overrides(["trajectory.amplitude=0.1"])        # stays inside: accepted
    check_trajectory(small, ref_t, Trajectory(small, ref_t))
    s, ref, tr = traj_of("planar3-line", "controller.phi1_min_sv=0.5")
    with pytest.raises(SpecError, match="Phi1"):
        check_trajectory(s, ref, tr)


def _excitation(name: str, *overrides: str, window=(1.0, 10.0), samples=300) -> np.ndarray:
    """Singular values (relative) of the reduced regressor X^T Y(q_d, dq_d, dq_d, ddq_d) stacked
    over the trajectory: how well it excites the identifiable combinations of theta."""
    _, ref, tr = traj_of(name, *overrides)
    rows = []
    for t in np.linspace(*window, samples):
        d = tr.desired(t)
        rows.append(ref.X(d["q"]).T @ ref.regressor(d["q"], d["dq"], d["dq"], d["ddq"]))
    sv = np.linalg.svd(np.vstack(rows), compute_uv=False)
    return sv / sv[0]


def test_default_sinusoids_are_persistently_exciting():
    """The stacked reduced regressor of the default planar3 trajectory has the rank of random
    constrained states (9: the identifiable combinations) with a smallest singular value
    > 1e-3 of the largest; one harmonic at equal frequencies (phase-locked joints) excites the
    same rank 80x more weakly. The base-parameter count is that of random states."""
    _, ref, _ = traj_of("planar3-line")
    rng = np.random.default_rng(9)
    rand = []
    for _ in range(200):
        q, dq, ddq = ref.complete(ref.q_nominal[ref.ind] + 0.3 * rng.uniform(-1, 1, ref.m),
                                  rng.standard_normal(ref.m), rng.standard_normal(ref.m))
        rand.append(ref.X(q).T @ ref.regressor(q, dq, dq, ddq))
    sr = np.linalg.svd(np.vstack(rand), compute_uv=False)
    k = int(np.sum(sr > 1e-8 * sr[0]))
    good = _excitation("planar3-line")
    locked = _excitation("planar3-line", "trajectory.harmonics=1", "trajectory.frequency=[0.3, 0.3]")
    assert k == 9 and int(np.sum(good > 1e-8)) == k
    assert good[k - 1] > 1e-3 and good[k - 1] > 10 * locked[k - 1]
