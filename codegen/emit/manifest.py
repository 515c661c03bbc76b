"""manifest.json: what a generated directory holds, for users and for the ctypes loader.
Keys per issue 4: spec (as read) and its hash, tool and CasADi versions, dimensions, joint
names, partition, parameter order, functions {symbol, role, inputs, outputs}, operation counts,
RAM/ROM bytes."""
from __future__ import annotations

import copy
import json

import casadi as ca

from .. import __version__, composite, limits
from ..laws import REF_PARTS, Law, step_flops
from ..model import flops
from ..robot import BUILTIN_MODELS
from ..status import DIAGNOSTICS, STATUS
from ..toolchain import BUILD_PROFILES
from .table import REAL_BYTES, TableData

PARAMETER_ORDER = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")


STEP_ROLES = ("step", "step_tau")      # in NAME_casadi.c; every other role in NAME_roles.c


def is_role(role: str) -> bool:
    """Whether a function is one of the model functions exported by role (NAME_roles.c, built
    for `ahc verify` only), not a stage of the step (NAME_casadi.c)."""
    return role not in STEP_ROLES


def library(name: str, role: str) -> str:
    """The shared library (lib<this>.so) a function of the controller `name` is in."""
    return f"{name}_roles" if is_role(role) else name


def _io(f: ca.Function, out: bool) -> list:
    n = f.n_out() if out else f.n_in()
    names = f.name_out() if out else f.name_in()
    sps = [f.sparsity_out(i) if out else f.sparsity_in(i) for i in range(n)]
    return [{"name": names[i], "shape": [sps[i].size1(), sps[i].size2()],
             "nnz": sps[i].nnz()} for i in range(n)]


def composite_size(mdl) -> int:
    """Length of the composite law's state (0 without it: gains.gamma_f = 0)."""
    return composite.state_size(mdl.robot, mdl.part.dep) if mdl.spec["gains.gamma_f"] > 0 \
        else 0


def state_layout(law: Law, table: TableData, work: dict) -> dict:
    """Members of NAME_state as (member, count, C size): the C struct is emitted from this, its
    sizes in the header's macros, so the byte count below equals sizeof(NAME_state) on LP64
    (checked against the library in the tests). `work`: the stages' work sizes as the exported
    C reports them (casadi_c.work_sizes; the arrays they share); a kind of size 0 has no member."""
    mdl = law.model
    sp = mdl.spec
    nm = sp.name
    desired = sp["controller.scheme"] == "le-desired"
    # the interpolated table row (decimation > 1); at decimation 1 the row is read in place
    row = table.rows.shape[1] if table.rows is not None and table.decimation > 1 else 0
    comp = composite_size(mdl)
    mid = law.functions["step"].sparsity_out(1).nnz()

    def m(member, count, size=None):
        return (member, count, size or str(count))
    extra = [m("e", mdl.n, f"{nm}_NQ"), m("tau_y", mdl.n, f"{nm}_NQ"),
             m("ed", mdl.r * mdl.m, f"{nm}_NC * {nm}_NM") if sp["table.storage"] == "float32"
             else m("ed", 1)] if desired else []
    if row:
        extra.append(m("row", row, f"{nm}_TABLE_ROW"))
    if sp["controller.adaptation"] == "physical":
        # det J' of each updated link at theta and at theta_next (double-buffered like them):
        # the physical update's projection reads it, its certificate keeps it up to date
        nl = len(law.stages.updated)
        extra.append(m("det", 2 * max(nl, 1), f"2 * {nm}_NUPDATED"))
    sizes = {"NCOMP": (max(comp, 1), "the composite filters' state (1: unused)"),
             "NMID": (max(mid, 1), "what stage 1 hands to stage 2"),
             "NUPDATED": (max(len(law.stages.updated), 1), "links the parameter update moves")}
    work_members = {k: m(k, work[k], f"{nm}_WORK_{k.upper()}") for k in work if work[k]}
    return {
        # theta and theta_next in one array, `cur` says which half is theta: a committed step
        # flips it instead of copying
        "real": [m("theta", 2 * mdl.n_estimates, f"2 * {nm}_NP"),
                 m("z", mdl.r, f"{nm}_NC"), m("z_next", mdl.r, f"{nm}_NC"),
                 m("comp", max(comp, 1), f"{nm}_NCOMP"), m("comp_next", max(comp, 1), f"{nm}_NCOMP"),
                 m("tau", mdl.n, f"{nm}_NQ"), m("phi", mdl.r, f"{nm}_NC"), m("sv", 1),
                 m("q_last", mdl.n, f"{nm}_NQ"),
                 m("ref", 3 * mdl.m + mdl.r, f"{nm}_NREF"), m("g", mdl.n_estimates, f"{nm}_NP"),
                 m("mid", max(mid, 1), f"{nm}_NMID"), m("sc", 2 * mdl.n, f"2 * {nm}_NQ"),
                 *extra, *[work_members[k] for k in ("w",) if k in work_members]],
        "pointer": [work_members[k] for k in ("arg", "res") if k in work_members],
        "long": [m("sample", 1), m("stale", 1), m("no_contact", 1),
                 m("diag", len(DIAGNOSTICS), f"{nm}_NDIAG")],
        "int": [*[work_members[k] for k in ("iw",) if k in work_members],
                m("initialised", 1), m("have_last", 1), m("cur", 1)],
        "sizes": sizes,
    }


# Members of NAME_state that are scalars (the others are arrays, whatever their count)
SCALARS = ("sample", "stale", "no_contact", "initialised", "have_last", "cur")


def stage_work(c: str, law: Law) -> dict:
    """The largest work size of each kind over the step's stages, as NAME_casadi.c reports
    them (the stages share the state's work arrays)."""
    from . import casadi_c
    sizes = [casadi_c.work_sizes(c, f.name()) for f in law.step_functions]
    return {k: max(s[k] for s in sizes) for k in casadi_c.WORK_KINDS}


def state_bytes(layout: dict, real_bytes: int = 8) -> int:
    """sizeof(NAME_state) on LP64, for reals of real_bytes (build.real)."""
    size = sum(c for _, c, _ in layout["real"]) * real_bytes
    size = (size + 7) // 8 * 8 + sum(c for _, c, _ in layout["pointer"]) * 8
    size += 8 * sum(c for _, c, _ in layout["long"]) + 4 * sum(c for _, c, _ in layout["int"])
    return (size + 7) // 8 * 8


def resolved_raw(mdl) -> dict:
    """The spec as read, with a URDF path resolved to the file loaded, so that the manifest's
    spec works from any directory (verify, simulate DIR)."""
    raw = copy.deepcopy(mdl.spec.raw)
    if raw.get("robot", {}).get("urdf") not in (None, *BUILTIN_MODELS):
        raw["robot"]["urdf"] = mdl.robot.urdf
    return raw


def _limits(mdl) -> dict:
    """The envelope's numbers (codegen.limits), with None where there is no bound."""
    env = limits.limits(mdl.spec, mdl.robot, mdl.r, mdl.n_estimates // mdl.p)

    def num(x):
        return [num(v) for v in x] if isinstance(x, (list, tuple)) else \
            (None if float(x) >= limits.NONE else float(x))
    return {"effort": num(env.effort.tolist()), "dq_max": num(env.dq_max.tolist()),
            "q_jump": env.q_jump, "force_max": env.force_max,
            "theta_step": num(env.theta_step.tolist()), "z_max": num(env.z_max.tolist()),
            "stale_samples": env.stale_samples, "contact_min": env.contact_min,
            "contact_samples": env.contact_samples}


def manifest(law: Law, table: TableData, work: dict, files: list[str]) -> dict:
    mdl = law.model
    sp = mdl.spec
    rob, part = mdl.robot, mdl.part
    layout = state_layout(law, table, work)
    return {
        "generated_by": f"ahc {__version__}; do not edit: regenerate instead",
        "tool_version": __version__,
        "casadi_version": ca.__version__,
        "name": sp.name,
        "spec_hash": sp.hash,
        "spec": resolved_raw(mdl),
        "scheme": sp["controller.scheme"],
        "estimates": sp["controller.estimates"],
        "rate": sp["controller.rate"],
        "dimensions": {"nq": mdl.n, "nc": mdl.r, "nm": mdl.m, "np": mdl.n_estimates,
                       "p": mdl.p, "nref": 3 * mdl.m + mdl.r},
        "joint_names": list(rob.joint_names),
        "partition": {"dependent": [rob.joint_names[i] for i in part.dep],
                      "independent": [rob.joint_names[i] for i in part.ind],
                      "dep": list(part.dep), "ind": list(part.ind)},
        "parameter_order": list(PARAMETER_ORDER),
        "theta_layout": ("[theta1; theta2], each 10 n, link by link"
                         if sp["controller.estimates"] == "split" else "theta, 10 n, link by link"),
        "ref_layout": list(REF_PARTS),
        "status": {str(k): {"macro": f"{sp.name}_{v[0]}", "message": v[1]}
                   for k, v in STATUS.items()},
        "diagnostics": [{"name": k, "meaning": v} for k, v in DIAGNOSTICS],
        "limits": _limits(mdl),
        "functions": [{"symbol": fn.name(), "role": role, "library": library(sp.name, role),
                       "inputs": _io(fn, False),
                       "outputs": _io(fn, True), "instructions": fn.n_instructions(),
                       "flops": flops(fn)}
                      for role, fn in law.functions.items()],
        "step_flops": step_flops(law, table.y_nnz),
        "build": {"profile": sp["build.profile"], "real": sp["build.real"],
                  "flags": list(BUILD_PROFILES[sp["build.profile"]])},
        "table": {"embedded": table.samples > 0, "samples": table.samples, "steps": table.steps,
                  "decimation": table.decimation,
                  "storage": sp["table.storage"] if table.rows is not None else None,
                  "row_length": 0 if table.rows is None else int(table.rows.shape[1]),
                  "regressor_nnz": table.y_nnz},
        "bytes": {"state": state_bytes(layout, REAL_BYTES[sp["build.real"]]),
                  "work": (work["w"] * REAL_BYTES[sp["build.real"]] + work["iw"] * 4
                           + (work["arg"] + work["res"]) * 8),
                  "trajectory": table.ref_bytes, "table": table.table_bytes,
                  "note": "state and work on LP64; work (CasADi's arg, res, iw, w) is inside the state; "
                          "the stages keep their intermediates on the stack: `ahc build` "
                          "reports NAME_step's worst-case stack and code size in "
                          "build/report.json"},
        "files": sorted(files),
    }


def dumps(data: dict) -> str:
    return json.dumps(data, indent=2, sort_keys=False) + "\n"
