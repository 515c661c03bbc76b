"""One page of a simulation: joint position errors, force against desired, parameter estimates,
torques (matplotlib, Agg backend: no display needed). The title says which controller ran."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
import numpy as np  # noqa: E402
from matplotlib.backend_bases import FigureCanvasBase  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

# The formats savefig takes from a file's suffix (simulate checks --plot against it first).
FORMATS = tuple(sorted(FigureCanvasBase.get_supported_filetypes()))


def plot(result, path: str | Path, title: str | None = None) -> Path:
    """Write the four-panel page of a simulate.Result to path (format from the suffix, one of
    FORMATS); returns the path."""
    fig = figure(result, title)
    path = Path(path)
    try:
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)
    return path


def figure(result, title: str | None = None):
    """The four-panel matplotlib Figure of a simulate.Result (the caller closes it)."""
    t = result.t
    fig, ax = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    names = result.meta["joint_names"]
    ind = result.meta["ind"]

    a = ax[0, 0]
    err = np.abs(result.q[:, ind] - result.q2d)
    for j, i in enumerate(ind):
        a.semilogy(t, np.maximum(err[:, j], 1e-16), lw=0.8, label=names[i])
    a.set_ylabel("|q2 - q2d| (rad)")
    a.set_title("joint position errors (independent joints)")
    a.legend(fontsize=7, ncol=2)

    a = ax[0, 1]
    for k in range(result.f.shape[1]):
        a.plot(t, result.f[:, k], lw=0.8, label=f"f[{k}]")
        a.plot(t, result.f_d[:, k], "k--", lw=0.8, label=f"desired f[{k}]")
    a.set_ylabel("normal force (N)")
    a.set_title("contact force against desired")
    a.legend(fontsize=7)

    a = ax[1, 0]
    p = result.theta_true.size
    th = result.theta
    split = th.shape[1] == 2 * p
    for j in range(p // 10):
        line, = a.plot(t, th[:, 10 * j], lw=0.8, label=f"link {j + 1}")
        if split:
            a.plot(t, th[:, p + 10 * j], "--", color=line.get_color(), lw=0.8)
        a.axhline(result.theta_true[10 * j], color=line.get_color(), ls=":", lw=0.8)
    a.set_ylabel("mass estimates (kg)")
    a.set_title("parameter estimates: link masses")
    # one entry a link (colour) beside the panel, and the line styles once, so that no legend
    # covers the curves (Panda: 7 links x 2 estimates)
    links = a.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    a.add_artist(links)
    styles, labels = (("-", "--", ":"), ("theta1", "theta2", "true")) if split else \
        (("-", ":"), ("estimate", "true"))
    a.legend([Line2D([], [], color="k", lw=0.8, ls=x) for x in styles], labels, fontsize=7,
             loc="lower left", bbox_to_anchor=(1.01, 0.0), borderaxespad=0)
    a.set_xlabel("t (s)")

    a = ax[1, 1]
    for i in range(result.tau.shape[1]):
        a.plot(t, result.tau[:, i], lw=0.8, label=names[i])
    a.set_ylabel("tau (N m)")
    a.set_title("joint torques")
    a.legend(fontsize=7, ncol=2)
    a.set_xlabel("t (s)")

    who = "C controller" if result.meta.get("controller") == "c" else "Python reference"
    fig.suptitle(title or f"{result.meta['name']}: {result.meta['scheme']} "
                 f"({result.meta['estimates']}), {who}, {result.meta['sensor']} sensor"
                 + (f" - {_stop_word(result.summary)} at {result.summary['diverged_at']:.3f} s"
                    if result.summary["diverged"] else ""))
    fig.tight_layout()
    return fig


def plot_contact(result, path: str | Path, title: str | None = None) -> Path:
    """The contact page of a MuJoCo run (result.extra): normal force against desired with the
    samples where the tip did not press, tangential force and the friction bound, penetration,
    the surface residual phi (negative: pressed in)."""
    t, ex = result.t, result.extra
    fig, ax = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    a = ax[0, 0]
    for k in range(result.f.shape[1]):
        a.plot(t, result.f[:, k], lw=0.8, label=f"normal f[{k}]")
        a.plot(t, result.f_d[:, k], "k--", lw=0.8, label=f"desired f[{k}]")
        lost = result.f[:, k] <= 0
        if lost.any():
            a.plot(t[lost], np.zeros(lost.sum()), "r|", ms=8, label="not pressing")
    a.set_ylabel("normal force (N)")
    a.set_title("normal contact force (MuJoCo) against desired")
    a.legend(fontsize=7)
    a = ax[0, 1]
    mu = result.meta.get("mujoco", {}).get("friction", 0.0)
    for k in range(ex["f_tangential"].shape[1]):
        a.plot(t, ex["f_tangential"][:, k], lw=0.8, label=f"tangential [{k}]")
        if mu > 0:
            a.plot(t, mu * np.maximum(result.f[:, k], 0), "k:", lw=0.8, label=f"mu f[{k}]")
    a.set_ylabel("tangential force (N)")
    a.set_title("friction force")
    a.legend(fontsize=7)
    a = ax[1, 0]
    for k in range(ex["penetration"].shape[1]):
        a.plot(t, 1e3 * ex["penetration"][:, k], lw=0.8, label=f"penetration [{k}]")
    a.set_ylabel("penetration (mm)")
    a.set_title("penetration depth")
    a.legend(fontsize=7)
    a.set_xlabel("t (s)")
    a = ax[1, 1]
    b = a.twinx()
    for k in range(result.phi.shape[1]):
        a.plot(t, 1e3 * result.phi[:, k], lw=0.8, label=f"phi[{k}]")
        b.plot(t, ex["in_contact"][:, k], "C1", lw=0.5, alpha=0.6, label=f"in contact [{k}]")
    a.set_ylabel("phi (mm)")
    b.set_ylabel("in contact (0/1)")
    b.set_ylim(-0.05, 1.5)
    a.set_title("surface residual phi(q) (negative: pressed in), contact state")
    a.legend(fontsize=7, loc="upper left")
    b.legend(fontsize=7, loc="upper right")
    a.set_xlabel("t (s)")
    m = result.meta.get("mujoco", {})
    fig.suptitle(title or f"{result.meta['name']}: MuJoCo contact, stiffness "
                 f"{m.get('stiffness', float('nan')):g} N/m, friction {mu:g}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _stop_word(summary: dict) -> str:
    """How a title names an early stop (harness.sim.simulate.Diverged.cause)."""
    return {"controller": "stopped on a controller error",
            "state": "stopped on the plant's state"}.get(summary.get("stop_cause"), "diverged")
