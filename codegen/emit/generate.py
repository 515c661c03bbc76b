"""`generate_c(spec, out_dir, desired)`: the whole generated directory of one controller,
written into a temporary directory beside the target and moved into place, so a failure leaves
no half-written output."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from .. import __version__, estimates, limits, toolchain
from ..errors import SpecError
from ..laws import Law, build_law, update_tables
from ..model import Model, build
from ..spec import Spec, desired_steps, load, parse  # noqa: F401 (desired_steps re-exported)
from ..status import DIAGNOSTICS
from ..toolchain import BUILD_SUBDIR
from . import casadi_c, cformat, manifest, render, trig
from .cformat import comment
from .table import (REAL_BYTES, Desired, TableData, build_table, row_length, segments,
                    stored_count)

# What generate-c may embed (the desired trajectory, and le-desired's regressor table), in MB of
# array data (1 MB = 1e6 bytes), checked before the samples are computed. A 5 s Panda le-desired
# table is 20 MB (36 MB of C); the largest Cortex-M7 parts have 2 MB of flash. Override with
# `ahc generate-c --max-table-mb`.
MAX_TABLE_MB = 8.0
# The longest C literal of one number with its ", ": repr of a double is at most 24 characters
# (-1.2345678901234567e-308), a float32 with its f suffix at most 15 (-1.17549435e-38f).
_DOUBLE_TEXT, _SINGLE_TEXT = 26, 17


@dataclass(frozen=True)
class SizeEstimate:
    """What the arrays of NAME_traj.c will hold, known before any sample is computed."""
    steps: int              # control steps covered
    samples: int            # stored rows S
    ref_numbers: int        # S (3m + r)
    table_numbers: int      # S x row (le-desired)
    array_bytes: int        # ref and table in memory (= manifest bytes.trajectory + table)
    c_bytes_max: int        # upper bound of NAME_traj.c's size
    name: str               # the controller's NAME

    def text(self) -> str:
        return (f"{self.samples} stored samples: {self.array_bytes / 1e6:.3g} MB of arrays, "
                f"{self.name}_traj.c up to {self.c_bytes_max / 1e6:.3g} MB")


def estimate_sizes(law: Law, steps: int) -> SizeEstimate:
    mdl, sp = law.model, law.model.spec
    S = stored_count(steps, sp["table.decimation"])
    nref = 3 * mdl.m + mdl.r
    ref = S * nref
    table = 0
    single = False
    if sp["controller.scheme"] == "le-desired":
        table = S * row_length(segments(law.table_sparsity), mdl.r, mdl.m)
        single = sp["table.storage"] == "float32"
    array = REAL_BYTES[sp["build.real"]] * ref + (4 if single else 8) * table
    text = _DOUBLE_TEXT * ref + (_SINGLE_TEXT if single else _DOUBLE_TEXT) * table \
        + 16 * S + 4096      # row braces and newlines, banner, headers
    return SizeEstimate(steps, S, ref, table, array, text, sp.name)


def check_budget(est: SizeEstimate, max_table_mb: float = MAX_TABLE_MB) -> None:
    """SpecError when the embedded arrays exceed max_table_mb (before any work on them)."""
    if est.array_bytes > max_table_mb * 1e6:
        raise SpecError(f"the embedded trajectory and table would take {est.text()}, above the "
                        f"budget of {max_table_mb:g} MB: shorten trajectory.duration, raise "
                        f"table.decimation, choose table.storage = \"sparse\" or \"float32\", "
                        f"or raise the budget (generate-c --max-table-mb)")


def _context(law: Law, table: TableData, work: dict) -> dict:
    mdl = law.model
    sp = mdl.spec
    name = sp.name
    rob = mdl.robot
    layout = manifest.state_layout(law, table, work)
    env = limits.limits(sp, rob, mdl.r, mdl.n_estimates // mdl.p)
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
        "scalars": manifest.SCALARS,
        "limits": env,
        # the largest |q - q_last| a sample, as the reference controller computes it
        "q_step_max": 1.0 / sp["controller.rate"] * env.dq_max + env.q_jump,
        "diagnostics": [(i, k, v) for i, (k, v) in enumerate(DIAGNOSTICS)],
        "diag_index": {k: i for i, (k, _) in enumerate(DIAGNOSTICS)},
        "physical": sp["controller.adaptation"] == "physical",
        "floors": np.tile(estimates.floors(sp, rob.theta_vector()), mdl.n_estimates // mdl.p),
        "theta0": mdl.theta0(),
        "joints": [comment(j) for j in rob.joint_names],
        "dep": [comment(rob.joint_names[i]) for i in mdl.part.dep],
        "ind": [comment(rob.joint_names[i]) for i in mdl.part.ind],
        "layout": layout, "real": sp["build.real"],
        "state_bytes": manifest.state_bytes(layout, REAL_BYTES[sp["build.real"]]),
        "work": work,
        "status": [(code, f"{name}_{m}", msg) for code, (m, msg) in manifest.STATUS.items()],
        "functions": [(role, fn.name(), fn.n_instructions()) for role, fn in law.functions.items()],
        "table": table, "desired": sp["controller.scheme"] == "le-desired",
        "embedded": table.samples > 0,
        "row_len": 0 if table.rows is None else int(table.rows.shape[1]),
        "storage": sp["table.storage"],
        "upd": update_tables(law), "trig": trig.context(mdl.n),
        "profile": sp["build.profile"], "opt_flags": " ".join(toolchain.BUILD_PROFILES[
            sp["build.profile"]]), "strict_warnings": " ".join(toolchain.STRICT_WARNINGS),
        "dep_index": list(mdl.part.dep),
        # le-desired: the kernels read the table row in place at decimation 1, else the
        # interpolated (double) row; each row of Yd as [(lo, len, offset) of its runs] and its
        # estimate half
        "row_real": f"{name}_table_real" if sp["table.decimation"] == 1 else "double",
        "row_lines": 0 if table.rows is None else -(-int(table.rows.shape[1]) * (
            4 if table.single else 8) // 64),
        "table_rows": [(i, law.stages.row_half[i], [(lo, ln, off) for j, lo, ln, off in
                                                     table.segments if j == i])
                       for i in range(mdl.n)] if table.segments else [],
    }


DesiredSource = Desired | Callable[[], Desired] | None


def render_files(spec_or_model: Spec | Model, desired: DesiredSource = None,
                 max_table_mb: float = MAX_TABLE_MB) -> dict[str, str]:
    """file name -> text of the generated directory (nothing written). `desired`: the samples, or
    a function that computes them (called only once the sizes are within max_table_mb; it must
    cover trajectory.duration)."""
    mdl = spec_or_model if isinstance(spec_or_model, Model) else build(spec_or_model)
    law = build_law(mdl)
    embed = mdl.spec["trajectory.embed"]
    if desired is not None:
        steps = len(desired) if isinstance(desired, Desired) else mdl.spec.steps
        if embed:
            check_budget(estimate_sizes(law, steps), max_table_mb)
        if not isinstance(desired, Desired):
            desired = desired()      # the caller's checks (the stability gate) run on it too
    table = build_table(law, desired if embed else None)
    name = mdl.spec.name
    real = mdl.spec["build.real"]
    ban = render.banner("casadi CodeGenerator", name, mdl.spec.hash, "c")
    files = {}
    for roles, stem in ((False, f"{name}_casadi"), (True, f"{name}_roles")):
        fns = [f for role, f in law.functions.items() if manifest.is_role(role) == roles]
        c, h = casadi_c.export(name, fns, roles, "double" if roles else real,
                               frozenset({law.functions["step_tau"].name()}))
        files[f"{stem}.c"], files[f"{stem}.h"] = ban + c, ban + h
    work = manifest.stage_work(files[f"{name}_casadi.c"], law)
    rendered = render.render_all(_context(law, table, work))
    if real == "float":
        rendered = {f: cformat.single_precision(t) if f.endswith((".c", ".h")) else t
                    for f, t in rendered.items()}
    files.update(rendered)
    files["manifest.json"] = manifest.dumps(
        manifest.manifest(law, table, work, list(files) + ["manifest.json"]))
    return files


_TMP_SUFFIX = len(".") + len(".tmp-") + 8      # write_atomic's mkdtemp name around out.name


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
    above = next(p for p in out.parents if p.exists())
    if not above.is_dir():
        raise SpecError(f"output directory {str(out_dir)!r}: {str(above)!r} is not a directory")
    try:
        name_max = os.pathconf(above, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    if len(out.name.encode()) + _TMP_SUFFIX > name_max:    # the temporary sibling's name too
        raise SpecError(f"output directory {str(out_dir)!r}: the name is longer than "
                        f"{name_max - _TMP_SUFFIX} bytes")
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


def generate_c(spec: Spec | Model, out_dir: str | Path, desired: DesiredSource = None,
               root: str | Path | None = None, max_table_mb: float = MAX_TABLE_MB) -> Path:
    """Emit the C controller of a spec into out_dir: created, or replaced as a whole when it is
    empty or an earlier generated controller (`owned`); any other existing directory is refused
    with a SpecError and left untouched. `desired`: the desired samples at the control rate, or a
    function computing them (required for le-desired; see render_files). The embedded arrays
    must fit max_table_mb (SpecError before they are computed). Returns the directory."""
    out = resolve_output(out_dir, root)
    files = render_files(spec, desired, max_table_mb)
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

