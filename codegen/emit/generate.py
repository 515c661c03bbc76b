"""`generate_c(spec, out_dir, desired)`: the whole generated directory of one controller,
written into a temporary directory beside the target and moved into place, so a failure leaves
no half-written output."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from .. import __version__, estimates
from ..errors import SpecError
from ..laws import Law, build_law
from ..model import Model, build
from ..spec import Spec, load, parse
from . import casadi_c, manifest, render
from .cformat import comment
from .table import Desired, TableData, build_table


def _context(law: Law, table: TableData) -> dict:
    mdl = law.model
    sp = mdl.spec
    name = sp.name
    rob = mdl.robot
    layout = manifest.state_layout(law, table)
    return {
        "name": name, "spec_hash": sp.hash, "tool_version": __version__,
        "casadi_version": ca.__version__, "scheme": sp["controller.scheme"],
        "estimates": sp["controller.estimates"],
        "nq": mdl.n, "nc": mdl.r, "nm": mdl.m, "np": mdl.n_estimates, "p": mdl.p,
        "nref": 3 * mdl.m + mdl.r, "rate": sp["controller.rate"],
        "dt": 1.0 / sp["controller.rate"],
        "phi_tol": sp["controller.phi_tol"], "phi1_min_sv": sp["controller.phi1_min_sv"],
        "k_fi": sp["gains.K_fi"],
        "n_comp": manifest.composite_size(mdl),
        "physical": sp["controller.adaptation"] == "physical",
        "floors": np.tile(estimates.floors(sp, rob.theta_vector()), mdl.n_estimates // mdl.p),
        "theta0": mdl.theta0(),
        "joints": [comment(j) for j in rob.joint_names],
        "dep": [comment(rob.joint_names[i]) for i in mdl.part.dep],
        "ind": [comment(rob.joint_names[i]) for i in mdl.part.ind],
        "layout": layout, "state_bytes": manifest.state_bytes(layout),
        "work": manifest.work_sizes(layout),
        "status": [(code, f"{name}_{m}", msg) for code, (m, msg) in manifest.STATUS.items()],
        "functions": [(role, fn.name(), fn.n_instructions()) for role, fn in law.functions.items()],
        "table": table, "desired": sp["controller.scheme"] == "le-desired",
        "row_len": 0 if table.rows is None else int(table.rows.shape[1]),
        "storage": sp["table.storage"],
    }


def render_files(spec_or_model: Spec | Model, desired: Desired | None = None) -> dict[str, str]:
    """file name -> text of the generated directory (nothing written)."""
    mdl = spec_or_model if isinstance(spec_or_model, Model) else build(spec_or_model)
    law = build_law(mdl)
    table = build_table(law, desired)
    name = mdl.spec.name
    c, h = casadi_c.export(name, list(law.functions.values()))
    ban = render.banner("casadi CodeGenerator", name, mdl.spec.hash, "c")
    files = {f"{name}_casadi.c": ban + c, f"{name}_casadi.h": ban + h}
    files.update(render.render_all(_context(law, table)))
    files["manifest.json"] = manifest.dumps(
        manifest.manifest(law, table, list(files) + ["manifest.json"]))
    return files


# What `ahc build` adds inside a generated directory; it is ours to replace too.
BUILD_SUBDIR = "build"


def resolve_output(out_dir: str | Path, root: str | Path | None = None) -> Path:
    """The output directory, refused if it escapes `root` (default: no constraint) or if it
    exists and holds anything an earlier generate-c did not write (see `owned`)."""
    out = Path(os.path.abspath(out_dir))
    if root is not None:
        base = Path(os.path.abspath(root))
        if out != base and base not in out.parents:
            raise SpecError(f"output directory {str(out_dir)!r} escapes {str(base)!r}; choose a "
                            f"directory inside it")
    if out.exists() and not out.is_dir():
        raise SpecError(f"output directory {str(out_dir)!r} exists and is not a directory")
    if out.is_dir() and not owned(out):
        raise SpecError(f"output directory {str(out_dir)!r} exists and holds files that "
                        f"`ahc generate-c` did not write; it is replaced only when it is empty or "
                        f"holds an earlier generated controller (choose a new directory)")
    return out


def owned(out: Path) -> bool:
    """Whether a directory may be replaced whole: empty, or a manifest.json of ours that lists
    every file beside it (plus the build/ folder of `ahc build`)."""
    entries = {p.name for p in out.iterdir()}
    if not entries:
        return True
    try:
        man = json.loads((out / "manifest.json").read_text())
        listed = set(man["files"]) if str(man.get("generated_by", "")).startswith("ahc ") \
            else None
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return listed is not None and entries <= listed | {BUILD_SUBDIR}


def write_atomic(files: dict[str, str], out: Path) -> None:
    """Write into a fresh temporary sibling of `out`, then swap it into place."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        for fname, text in files.items():
            if "/" in fname or fname.startswith("."):
                raise AssertionError(fname)
            (tmp / fname).write_text(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)      # mkdtemp makes it private; the output is not
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.rename(out, old / "d")
        os.rename(tmp, out)
        if old is not None:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def generate_c(spec: Spec | Model, out_dir: str | Path, desired: Desired | None = None,
               root: str | Path | None = None) -> Path:
    """Emit the C controller of a spec into out_dir: created, or replaced as a whole when it is
    empty or an earlier generated controller (`owned`); any other existing directory is refused
    with a SpecError and left untouched. `desired`: the desired samples at the control rate
    (required for le-desired). Returns the directory."""
    out = resolve_output(out_dir, root)
    files = render_files(spec, desired)
    write_atomic(files, resolve_output(out_dir, root))    # checked again: the work took a while
    return out


# --- the committed examples (generated/) --------------------------------------------------------

# dir name -> (example, scheme, trajectory duration in s). The duration keeps the committed
# trajectory arrays small; panda le-desired's regressor table stays under 2 MB.
EXAMPLES = {
    "planar3_line_ne": ("planar3-line", "ne", 1.0),
    "planar3_line_le_online": ("planar3-line", "le-online", 1.0),
    "planar3_line_le_desired": ("planar3-line", "le-desired", 1.0),
    "panda_plane_ne": ("panda-plane", "ne", 1.0),
    "panda_plane_le_online": ("panda-plane", "le-online", 1.0),
    "panda_plane_le_desired": ("panda-plane", "le-desired", 0.25),
}


def example_spec(dirname: str) -> Spec:
    """The spec of one committed example: the built-in one with name, scheme and duration set."""
    ex, scheme, duration = EXAMPLES[dirname]
    return renamed(load(ex).with_overrides([f'controller.scheme="{scheme}"',
                                            f"trajectory.duration={duration}"]), dirname)


def renamed(spec: Spec, name: str) -> Spec:
    """The spec with another `name` (checked as a C identifier like any spec name)."""
    raw = dict(spec.raw)
    raw["name"] = name
    out = parse(raw, text=spec.text + f"\n# name: {name}", source=spec.source)
    out.extra.update(spec.extra)
    return out


def generate_all(root: str | Path, sampler: Callable[[Model], Desired]) -> list[Path]:
    """Regenerate generated/<dir> for every committed example under root. `sampler` gives the
    desired samples of a model (the harness passes harness.trajectory's)."""
    out = []
    for dirname in EXAMPLES:
        mdl = build(example_spec(dirname))
        out.append(generate_c(mdl, Path(root) / dirname, sampler(mdl)))
    return out


def desired_steps(duration: float, rate: float) -> int:
    """Samples t_k = k / rate for k = 0..N-1 covering [0, duration]."""
    return int(np.floor(duration * rate + 1e-9)) + 1
