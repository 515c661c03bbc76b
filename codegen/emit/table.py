"""The desired trajectory as C arrays and, for le-desired, the regressor table along it (THEORY 6:
the memory the paper warns about).

Samples arrive at the control rate (t_k = k dt, k = 0..N-1) from the caller; codegen does not
build trajectories (harness.trajectory does) so the pipeline keeps its direction. With
table.decimation = k every k-th sample is stored and the C step interpolates linearly between
stored samples, S = ceil((N - 1) / k) + 1 of them covering all N steps. When k does not divide
N - 1 the last interval is shorter: the C step interpolates on a uniform grid, so the last stored
row is placed on the line through the sample before it and the end sample N - 1, one interval
on (`_keep_end`); the end sample is then reproduced and the last interval interpolated between
its true ends (harness.oracle.controllers.StoredSamples does the same).

A table row is [Yd nonzeros; vec(Ed)], Yd = Y(q_d, dq_d, dq_d, ddq_d) (n, p) in CasADi's
column-major nonzero order, Ed = E(q_d) (r, m) column-major. Storage (table.storage): dense (all
n p entries), sparse (the structural zeros of Y dropped; `index` gives each kept entry's
column-major position in Y) or float32 (dense, single precision).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import SpecError
from ..laws import Law, table_regressor


@dataclass
class Desired:
    """Desired samples at the control rate. q2d, dq2d, ddq2d (N, m); f_d (N, r) newtons;
    q_d, dq_d, ddq_d (N, n) the full desired state (q1d = Omega(q2d)), needed by le-desired."""
    q2d: np.ndarray
    dq2d: np.ndarray
    ddq2d: np.ndarray
    f_d: np.ndarray
    q_d: np.ndarray | None = None
    dq_d: np.ndarray | None = None
    ddq_d: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.asarray(self.q2d).shape[0])


@dataclass
class TableData:
    samples: int            # S stored samples (0: no trajectory embedded)
    decimation: int
    steps: int              # control steps the arrays cover
    ref: np.ndarray         # (S, 3m + r)
    rows: np.ndarray | None     # (S, row) le-desired
    index: np.ndarray | None    # (nnz,) sparse storage
    y_nnz: int
    single: bool

    @property
    def ref_bytes(self) -> int:
        return int(self.ref.size * 8)

    @property
    def table_bytes(self) -> int:
        if self.rows is None:
            return 0
        idx = 0 if self.index is None else 4 * self.index.size
        return int(self.rows.size * (4 if self.single else 8) + idx)


def stored_count(steps: int, k: int) -> int:
    """S, the rows that cover `steps` control steps at decimation k (0 for no steps)."""
    return 0 if steps <= 0 else -(-(steps - 1) // k) + 1


def sample_indices(steps: int, k: int) -> np.ndarray:
    """The control steps whose samples the S rows are made of: 0, k, 2k, ... and the end."""
    S = stored_count(steps, k)
    return np.minimum(np.arange(S) * k, steps - 1)


def _keep_end(rows: np.ndarray, steps: int, k: int) -> np.ndarray:
    """rows (S, w) at sample_indices; the last replaced by its uniform-grid stand-in."""
    S = rows.shape[0]
    if S < 2 or (steps - 1) % k == 0:
        return rows
    span = steps - 1 - (S - 2) * k        # length of the last, shorter interval (< k)
    out = rows.copy()
    out[-1] = rows[-2] + (k / span) * (rows[-1] - rows[-2])
    return out


def build_table(law: Law, desired: Desired | None) -> TableData:
    mdl = law.model
    sp = mdl.spec
    scheme, k = sp["controller.scheme"], sp["table.decimation"]
    nref = 3 * mdl.m + mdl.r
    if desired is None or len(desired) == 0:
        if scheme == "le-desired":
            raise SpecError("controller.scheme: le-desired needs the desired trajectory to build "
                            "its table (generate it with `ahc generate-c`, which samples "
                            "[trajectory])")
        return TableData(0, k, 0, np.zeros((0, nref)), None, None, 0, False)
    N = len(desired)
    keep = sample_indices(N, k)
    ref = np.hstack([np.asarray(desired.q2d, float).reshape(N, -1),
                     np.asarray(desired.dq2d, float).reshape(N, -1),
                     np.asarray(desired.ddq2d, float).reshape(N, -1),
                     np.asarray(desired.f_d, float).reshape(N, -1)])
    if ref.shape[1] != nref:
        raise ValueError(f"desired samples: expected {nref} numbers a sample, got {ref.shape[1]}")
    if not np.all(np.isfinite(ref)):
        raise SpecError("trajectory: the desired samples are not finite")
    S = keep.size
    rows = index = None
    y_nnz = 0
    if scheme == "le-desired":
        if desired.q_d is None or desired.dq_d is None or desired.ddq_d is None:
            raise ValueError("le-desired needs the full desired state q_d, dq_d, ddq_d")
        f = table_regressor(mdl).map(S)
        Yd, Ed = f(*(np.asarray(x, float)[keep].T for x in (desired.q_d, desired.dq_d,
                                                            desired.ddq_d)))
        spy = law.table_sparsity
        y_nnz = spy.nnz()
        p = mdl.p
        Yd, Ed = np.array(ca.densify(Yd)), np.array(Ed)          # (n, S p), (r, S m)
        rows = np.empty((S, y_nnz + mdl.r * mdl.m))
        lin = np.array(spy.find(), dtype=np.int64)               # column-major positions
        for j in range(S):
            Yj = Yd[:, j * p:(j + 1) * p]
            rows[j, :y_nnz] = Yj.reshape(-1, order="F")[lin]
            rows[j, y_nnz:] = Ed[:, j * mdl.m:(j + 1) * mdl.m].reshape(-1, order="F")
        if sp["table.storage"] == "sparse":
            index = lin
        rows = _keep_end(rows, N, k)
        if not np.all(np.isfinite(rows)):
            raise SpecError("trajectory: the regressor table along it is not finite")
    return TableData(S, k, N, _keep_end(ref[keep], N, k), rows, index, y_nnz,
                     sp["table.storage"] == "float32")
