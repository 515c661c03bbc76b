"""The process environment numpy and OpenBLAS read when they load, for every ahc command (and
the tests): call `before_numpy()` before anything imports numpy. A user's own setting wins."""
from __future__ import annotations

import os


def _has_avx2_fma() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln.split() for ln in f if ln.startswith("flags")), [])
    except OSError:
        return False
    return "avx2" in flags and "fma" in flags


def before_numpy() -> None:
    """- OpenBLAS single-threaded: ahc's linear algebra is on matrices of a few hundred rows at
      most, where its threads only spin (on 2 cores they made generate-c's CPU time 2.5 -> 3.5 s).
    - generated/ must regenerate byte for byte on any machine like the one that wrote it, but
      the gains (LAPACK) and the trajectory tables (numpy's sin and cos) round differently with
      the vector units the libraries pick at load time: on an AVX-512 machine (Zen 4) all six
      committed examples came out different in the last digits. So both stay at the AVX2
      level, where generated/ was written: OpenBLAS's Haswell kernels (only where the CPU has
      AVX2 and FMA: elsewhere they would not run) and numpy without its AVX-512 loops."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if _has_avx2_fma():
        os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")
        os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR")
