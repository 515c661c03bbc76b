"""ctypes loader of a generated, compiled controller (STYLE 7): every signature is declared
once, in the two tables below (for the library's real type: build.real, double or float); the
loader checks that the library's casadi_int and casadi_real are int and that real type, and that
its versions match the manifest. A float library takes and returns float32 arrays inside; the
Python side keeps float64 (inputs are rounded to float32 on the way in).

- `CLibrary(dir)`: the shared library of a generated directory; `call(role, *inputs)` runs any
  exported CasADi function (standard C interface: arg, res, iw, w, mem) on numpy inputs (the
  role functions from lib<NAME>_roles.so, compiled on the first call: harness.compiled.build);
- `CController`: one NAME_state with the C API (init, step, theta, seek, status_str);
  `step(t, q, dq, f)` has the Python reference controller's API (harness.controllers);
- `c_controller(spec_or_dir, ref, traj)`: generate + build (for a spec) and load.
"""
from __future__ import annotations

import ctypes as C
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from codegen import __version__
from codegen.errors import SpecError
from codegen.limits import rejection
from harness.oracle.controllers import ControllerFault

from .build import build, read_manifest, real_of, roles_library, shared_library

_I = C.POINTER(C.c_int)
REALS = {"double": (C.c_double, np.float64), "float": (C.c_float, np.float32)}   # build.real


def api_signatures(real=C.c_double) -> dict:
    """NAME_<suffix> of the controller API: (restype, argtypes), for casadi_real `real`."""
    d = C.POINTER(real)
    return {
        "state_size": (C.c_size_t, []),
        "init": (C.c_int, [C.c_void_p, d]),
        "step": (C.c_int, [C.c_void_p, d, d, d, d, d]),
        "theta": (None, [C.c_void_p, d]),
        "set_theta": (C.c_int, [C.c_void_p, d]),
        "seek": (C.c_int, [C.c_void_p, C.c_long]),
        "reset": (C.c_int, [C.c_void_p]),
        "status_str": (C.c_char_p, [C.c_int]),
        "diagnostics": (None, [C.c_void_p, C.POINTER(C.c_long)]),
        "version": (C.c_char_p, []),
        "casadi_int_size": (C.c_int, []),
        "casadi_real_size": (C.c_int, []),
        "casadi_version_numbers": (None, [_I, _I, _I]),     # codegen.emit.casadi_c.VERSION_FN
    }


def casadi_signatures(real=C.c_double) -> dict:
    """<symbol>_<suffix> of every exported CasADi function ("" is the function itself)."""
    d = C.POINTER(real)
    return {
        "": (C.c_int, [C.POINTER(d), C.POINTER(d), _I, d, C.c_int]),
        "work": (C.c_int, [_I, _I, _I, _I]),
        "n_in": (C.c_int, []),
        "n_out": (C.c_int, []),
        "sparsity_in": (_I, [C.c_int]),
        "sparsity_out": (_I, [C.c_int]),
    }


API = api_signatures()      # of a double library


class ControllerError(ControllerFault):
    """A negative status of the compiled step (the C has set tau to zeros, kept its state)."""


def _bind(lib, symbol: str, sig: tuple):
    fn = getattr(lib, symbol)
    fn.restype, fn.argtypes = sig
    return fn


def _ptr(x: np.ndarray):
    """A pointer to x's numbers, of x's type (float64: double *, float32: float *)."""
    return x.ctypes.data_as(C.POINTER(np.ctypeslib.as_ctypes_type(x.dtype)))


def _sparsity(p) -> ca.Sparsity:
    """CasADi's compressed-column sparsity array [nrow, ncol, colind (ncol+1), row (nnz)],
    or [nrow, ncol, 1] for a dense matrix (colind[0] of a sparse one is 0)."""
    nrow, ncol = p[0], p[1]
    if p[2] == 1:
        return ca.Sparsity.dense(nrow, ncol)
    colind = [p[2 + j] for j in range(ncol + 1)]
    row = [p[3 + ncol + k] for k in range(colind[-1])]
    return ca.Sparsity(nrow, ncol, colind, row)


class CasadiFunction:
    """One exported CasADi function, called on dense numpy inputs (or the nonzeros, for a
    sparse input given as a 1-D array of length nnz); returns dense numpy outputs."""

    def __init__(self, lib, symbol: str, real: str = "double"):
        self.symbol = symbol
        ctype, self.dtype = REALS[real]
        f = {k: _bind(lib, symbol + ("_" + k if k else ""), sig)
             for k, sig in casadi_signatures(ctype).items()}
        self._f = f[""]
        self.sp_in = [_sparsity(f["sparsity_in"](i)) for i in range(f["n_in"]())]
        self.sp_out = [_sparsity(f["sparsity_out"](i)) for i in range(f["n_out"]())]
        sz = [C.c_int() for _ in range(4)]
        if f["work"](*[C.byref(s) for s in sz]) != 0:
            raise RuntimeError(f"{symbol}_work failed")
        n_arg, n_res, n_iw, n_w = (s.value for s in sz)
        ptr = C.POINTER(ctype)
        self._arg, self._res = (ptr * max(n_arg, 1))(), (ptr * max(n_res, 1))()
        self._iw, self._w = np.zeros(max(n_iw, 1), np.intc), np.zeros(max(n_w, 1), self.dtype)

    def __call__(self, *inputs) -> list[np.ndarray]:
        if len(inputs) != len(self.sp_in):
            raise TypeError(f"{self.symbol}: {len(self.sp_in)} inputs, got {len(inputs)}")
        keep = []
        for i, (x, sp) in enumerate(zip(inputs, self.sp_in)):
            x = np.asarray(x, float)
            if x.ndim == 1 and x.size == sp.nnz() and not sp.is_dense():
                nz = x
            else:
                dense = np.broadcast_to(x.reshape(sp.size1(), sp.size2(), order="F")
                                        if x.ndim == 1 else x, (sp.size1(), sp.size2()))
                nz = np.asarray(dense, float).reshape(-1, order="F")[list(sp.find())]
            nz = np.ascontiguousarray(nz, self.dtype)
            keep.append(nz)
            self._arg[i] = _ptr(nz)
        outs = [np.zeros(sp.nnz(), self.dtype) for sp in self.sp_out]
        for i, o in enumerate(outs):
            self._res[i] = _ptr(o)
        if self._f(self._arg, self._res, self._iw.ctypes.data_as(_I), _ptr(self._w), 0) != 0:
            raise RuntimeError(f"{self.symbol} returned an error")
        return [np.array(ca.DM(sp, o.astype(float))) for sp, o in zip(self.sp_out, outs)]


class CLibrary:
    """The compiled shared library of a generated directory, checked against its manifest."""

    def __init__(self, directory: str | Path, shared: str | Path | None = None):
        self.directory = Path(directory)
        self.manifest = read_manifest(directory)
        self.name = self.manifest["name"]
        path = Path(shared) if shared else self.directory / "build" / f"lib{self.name}.so"
        if not path.is_file():
            raise SpecError(f"{path}: not built; run `ahc build {directory}` first")
        self.shared = path
        self.lib = C.CDLL(str(path))
        self.real = real_of(self.manifest)
        if self.real not in REALS:
            raise RuntimeError(f"{self.name}: build.real {self.real!r} is not one of "
                               f"{', '.join(REALS)}")
        self.ctype, self.dtype = REALS[self.real]
        self.api = {k: _bind(self.lib, f"{self.name}_{k}", sig)
                    for k, sig in api_signatures(self.ctype).items()}
        self._check()
        dims = self.manifest["dimensions"]
        self.nq, self.nc, self.nm, self.np, self.nref = (dims[k] for k in
                                                         ("nq", "nc", "nm", "np", "nref"))
        self._roles = None
        self.functions = {f["role"]: CasadiFunction(self.lib, f["symbol"], self.real)
                          for f in self.manifest["functions"]
                          if f.get("library", self.name) == self.name}

    def _check(self) -> None:
        a = self.api
        if a["casadi_int_size"]() != C.sizeof(C.c_int) or \
                a["casadi_real_size"]() != C.sizeof(self.ctype):
            raise RuntimeError(f"{self.name}: casadi_int / casadi_real are not int / "
                               f"{self.real} (the manifest's build.real)")
        v = [C.c_int() for _ in range(3)]
        a["casadi_version_numbers"](*[C.byref(x) for x in v])
        cv = ".".join(str(x.value) for x in v)
        if cv != self.manifest["casadi_version"] or cv != ca.__version__:
            raise RuntimeError(f"{self.name}: built with CasADi {cv}, manifest says "
                               f"{self.manifest['casadi_version']}, Python has {ca.__version__}")
        ver = a["version"]().decode()
        if f"ahc {self.manifest['tool_version']};" not in ver or \
                self.manifest["spec_hash"] not in ver:
            raise RuntimeError(f"{self.name}: library version {ver!r} does not match its manifest")
        if self.manifest["tool_version"] != __version__:
            raise RuntimeError(f"{self.name}: generated by ahc {self.manifest['tool_version']}, "
                               f"this is ahc {__version__}; regenerate")

    def status_str(self, status: int) -> str:
        return self.api["status_str"](status).decode()

    def call(self, role: str, *inputs) -> list[np.ndarray]:
        if role not in self.functions:
            self._bind_roles()
        return self.functions[role](*inputs)

    def _bind_roles(self) -> None:
        """The role functions' library (built beside the main one on first use)."""
        if self._roles is None:
            self._roles = C.CDLL(str(roles_library(self.directory, self.shared.parent)))
            self.functions.update({f["role"]: CasadiFunction(self._roles, f["symbol"])
                                   for f in self.manifest["functions"]
                                   if f.get("library", self.name) != self.name})

    def controller(self, theta0=None, ref=None, traj=None) -> "CController":
        return CController(self, theta0, ref, traj)


class CController:
    """One controller state in C memory. step(t, q, dq, f) -> tau as harness.controllers does:
    the reference comes from `traj` at t when given, else from the embedded trajectory
    (le-desired: the table's sample round(t rate), sought when the clock is off, with its stored
    reference); a negative status raises ControllerError (the C side has set tau to zeros and
    kept its state), a positive one is a warning in `last_status`."""

    def __init__(self, lib: CLibrary, theta0=None, ref=None, traj=None):
        self.clib, self.traj, self.ref = lib, traj, ref
        self.dt = 1.0 / lib.manifest["rate"]
        self.scheme = lib.manifest["scheme"]
        self.split = lib.manifest["estimates"] == "split"
        self._state = C.create_string_buffer(lib.api["state_size"]())
        if lib.api["state_size"]() != lib.manifest["bytes"]["state"]:
            raise RuntimeError("sizeof(state) differs from the manifest")
        self.init(theta0)
        self.last_status = 0

    def init(self, theta0=None) -> None:
        dt = self.clib.dtype
        th = None if theta0 is None else np.ascontiguousarray(theta0, dt)
        if th is not None and th.shape != (self.clib.np,):
            raise ValueError(f"theta0: expected ({self.clib.np},), got {th.shape}")
        st = self.clib.api["init"](self._state, None if th is None else _ptr(th))
        if st != 0:
            raise ControllerError(st, self.clib.status_str(st))
        self._next = 0

    @property
    def theta(self) -> np.ndarray:
        out = np.zeros(self.clib.np, self.clib.dtype)
        self.clib.api["theta"](self._state, _ptr(out))
        return out.astype(float)

    @theta.setter
    def theta(self, value) -> None:
        """Replace the estimates (NAME_set_theta: the trajectory clock is kept)."""
        th = np.ascontiguousarray(value, self.clib.dtype).reshape(-1)
        if th.shape != (self.clib.np,):
            raise ValueError(f"theta: expected ({self.clib.np},), got {th.shape}")
        st = self.clib.api["set_theta"](self._state, _ptr(th))
        if st != 0:
            raise ControllerError(st, self.clib.status_str(st))

    def seek(self, k: int) -> int:
        st = self.clib.api["seek"](self._state, int(k))
        if st == 0:
            self._next = int(k)
        return st

    def step_raw(self, q, dq, f, ref=None) -> tuple[int, np.ndarray]:
        """(status, tau) of NAME_step; ref None: the embedded trajectory."""
        dt = self.clib.dtype
        q, dq, f = (np.ascontiguousarray(x, dt).reshape(-1) for x in (q, dq, f))
        if q.size != self.clib.nq or dq.size != self.clib.nq or f.size != self.clib.nc:
            raise ValueError("q, dq, f: wrong sizes")
        r = None if ref is None else np.ascontiguousarray(ref, dt).reshape(-1)
        if r is not None and r.size != self.clib.nref:
            raise ValueError(f"ref: expected {self.clib.nref} numbers")
        tau = np.zeros(self.clib.nq, dt)
        st = self.clib.api["step"](self._state, _ptr(q), _ptr(dq), _ptr(f),
                                   None if r is None else _ptr(r), _ptr(tau))
        tau = tau.astype(float)
        self.last_status = st
        if st >= 0:
            self._next += 1
        return st, tau

    def reference(self, t: float) -> np.ndarray:
        tr = self.traj
        return np.concatenate([tr.q2d(t), tr.dq2d(t), tr.ddq2d(t), np.atleast_1d(tr.force_d(t))])

    def step(self, t: float, q, dq, f_meas) -> np.ndarray:
        ref = None
        if self.scheme == "le-desired":
            k = int(round(t / self.dt))     # the table's sample (and its reference) at t
            if k != self._next:             # only when the clock is off: seek forgets q history
                self.seek(k)
        elif self.traj is not None:
            ref = self.reference(t)
        st, tau = self.step_raw(q, dq, np.atleast_1d(f_meas), ref)
        if st < 0:
            man, rob = self.clib.manifest, getattr(self.ref, "robot", None)
            raise ControllerError(st, rejection(
                st, dq, f_meas, man["limits"]["dq_max"], man["limits"]["force_max"],
                man["joint_names"], rob.kinds if rob else None) or self.clib.status_str(st))
        return tau

    @property
    def diag(self) -> dict:
        """NAME_diagnostics by name (as the reference controller's `diag`)."""
        names = [d["name"] for d in self.clib.manifest["diagnostics"]]
        out = (C.c_long * len(names))()
        self.clib.api["diagnostics"](self._state, out)
        return dict(zip(names, (int(x) for x in out)))


def c_controller(spec_or_dir, ref=None, traj=None, build_dir: str | Path | None = None):
    """A CController from a generated directory (built if needed), or from a spec: generated and
    built in a temporary directory that is removed once the library is loaded (le-desired embeds
    its table over trajectory.duration)."""
    if isinstance(spec_or_dir, (str, Path)) and Path(spec_or_dir, "manifest.json").is_file():
        directory = Path(spec_or_dir)
        return CLibrary(directory, shared_library(directory, build_dir)).controller(ref=ref,
                                                                                   traj=traj)
    from codegen import spec as spec_mod
    from codegen.emit import generate_c
    from codegen.model import build as build_model

    from .generate import sample_desired
    sp = spec_mod.load(spec_or_dir) if isinstance(spec_or_dir, (str, Path)) else spec_or_dir
    model = build_model(sp)
    desired = sample_desired(model) if sp["controller.scheme"] == "le-desired" or traj is None \
        else None
    with tempfile.TemporaryDirectory(prefix="ahc-c-") as tmp:
        directory = generate_c(model, Path(tmp) / sp.name, desired)
        b = build(directory, build_dir)
        # the loaded library stays mapped after its file is gone (dlopen)
        return CLibrary(directory, b.shared).controller(ref=ref, traj=traj)
