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

A table row is [Yd by rows; vec(Ed); padding], Yd = Y(q_d, dq_d, dq_d, ddq_d) (n, p) stored row
by row as runs of consecutive columns (`segments`: row, first column, length, offset), so the C
step forms Yd theta and Yd^T e over the row in place, one unit-stride loop a run; Ed = E(q_d)
(r, m) column-major; zeros pad the row to a multiple of ROW_ALIGN numbers. Storage
(table.storage): dense (a run a row: all p columns), sparse (the runs of Y's structural nonzeros:
exactly the nonzeros; Panda: 255 in 15 runs) or float32 (dense, single precision).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import SpecError
from ..laws import Law, table_regressor

REAL_BYTES = {"double": 8, "float": 4}       # build.real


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


ROW_ALIGN = 8          # a table row's length is a multiple of this (64 bytes of doubles)


@dataclass
class TableData:
    samples: int            # S stored samples (0: no trajectory embedded)
    decimation: int
    steps: int              # control steps the arrays cover
    ref: np.ndarray         # (S, 3m + r)
    rows: np.ndarray | None     # (S, row) le-desired
    segments: list | None       # (row, lo, len, offset) of each run of Yd in a table row
    y_nnz: int                  # numbers of Yd a table row stores (the sum of the lens)
    single: bool
    ref_real_bytes: int = 8     # the trajectory's numbers: build.real's size

    @property
    def ref_bytes(self) -> int:
        return int(self.ref.size * self.ref_real_bytes)

    @property
    def table_bytes(self) -> int:
        if self.rows is None:
            return 0
        return int(self.rows.size * (4 if self.single else 8))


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


def segments(sparsity: ca.Sparsity) -> list[tuple[int, int, int, int]]:
    """(row, lo, len, offset) of each run of consecutive structural nonzeros of Yd in `sparsity`
    (n, p) (a dense one: a run a row), row by row, one after the other in the table row."""
    pat = np.array(ca.DM(sparsity, 1)) != 0
    out, off = [], 0
    for i, row in enumerate(pat):
        cols = np.flatnonzero(row)
        if not cols.size:
            continue
        starts = np.r_[0, np.flatnonzero(np.diff(cols) > 1) + 1]
        ends = np.r_[starts[1:], cols.size]
        for a, b in zip(starts, ends):
            out.append((i, int(cols[a]), int(b - a), off))
            off += int(b - a)
    return out


def row_length(segs: list, r: int, m: int) -> int:
    """Numbers a table row holds: the Yd spans, Ed, then zeros to a multiple of ROW_ALIGN."""
    used = sum(ln for _, _, ln, _ in segs) + r * m
    return -(-used // ROW_ALIGN) * ROW_ALIGN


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
    rows = segs = None
    y_nnz = 0
    if scheme == "le-desired":
        if desired.q_d is None or desired.dq_d is None or desired.ddq_d is None:
            raise ValueError("le-desired needs the full desired state q_d, dq_d, ddq_d")
        f = table_regressor(mdl).map(S)
        Yd, Ed = f(*(np.asarray(x, float)[keep].T for x in (desired.q_d, desired.dq_d,
                                                            desired.ddq_d)))
        segs = segments(law.table_sparsity)
        y_nnz = sum(ln for _, _, ln, _ in segs)
        p, r, m = mdl.p, mdl.r, mdl.m
        Yd, Ed = np.array(ca.densify(Yd)), np.array(Ed)          # (n, S p), (r, S m)
        rows = np.zeros((S, row_length(segs, r, m)))
        for j in range(S):
            Yj = Yd[:, j * p:(j + 1) * p]
            for i, lo, ln, off in segs:
                rows[j, off:off + ln] = Yj[i, lo:lo + ln]
            rows[j, y_nnz:y_nnz + r * m] = Ed[:, j * m:(j + 1) * m].reshape(-1, order="F")
        rows = _keep_end(rows, N, k)
        if not np.all(np.isfinite(rows)):
            raise SpecError("trajectory: the regressor table along it is not finite")
    return TableData(S, k, N, _keep_end(ref[keep], N, k), rows, segs, y_nnz,
                     sp["table.storage"] == "float32", REAL_BYTES[sp["build.real"]])
