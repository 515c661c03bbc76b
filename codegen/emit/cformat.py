"""Numbers and text as they are pasted into C: every float through one formatter (shortest
round-trip repr, so the C double equals the Python one bit for bit), every comment checked."""
from __future__ import annotations

import math
import re

import numpy as np

from ..errors import SpecError

_SAFE_COMMENT = re.compile(r"^[A-Za-z0-9_ .,:;=+\-()\[\]<>|/#'\"]*$")


def real(x: float, single: bool = False) -> str:
    """A C literal of x: double (repr) or, single, the float32 value with an f suffix."""
    x = float(x)
    if not math.isfinite(x):
        raise SpecError(f"a value to emit as C is not finite ({x}); check the spec and trajectory")
    if single:
        s = str(np.float32(x))
        return (s if ("." in s or "e" in s) else s + ".0") + "f"
    return repr(x)


def reals(values, single: bool = False, per_line: int = 6) -> str:
    """Comma-separated literals, `per_line` a line (for array initialisers)."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if single or not np.all(np.isfinite(arr)):
        return _lines([real(v, single) for v in arr], per_line)    # real() names a non-finite
    return _lines(list(map(repr, arr.tolist())), per_line)         # real(v), without its cost


def rows(table, single: bool = False, per_line: int = 6, hexadecimal: bool = False) -> str:
    """The rows of a 2-D initialiser, "    {reals of the row}" joined by ",\n" (one finite
    check and one conversion for the whole table: trajectory tables hold 10^5 numbers).
    hexadecimal: C99 hexadecimal constants (0x1.8p+1) for a double table, the same bits as the
    decimal repr, which gcc reads in two thirds of the time (a 10 s Panda table: 0.9 -> 0.6 s
    CPU). A float build's text must stay decimal: single_precision suffixes only decimals."""
    arr = np.asarray(table, dtype=float)
    if single or not np.all(np.isfinite(arr)):
        return ",\n".join("    {" + reals(r, single, per_line) + "}" for r in arr)
    fmt = float.hex if hexadecimal else repr
    return ",\n".join("    {" + _lines(list(map(fmt, r)), per_line) + "}" for r in arr.tolist())


def _lines(vals: list, per_line: int) -> str:
    if not vals:
        return "0"
    return ",\n    ".join(", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line))


# C floating literals (2., 1.5e-03, 1e300; not 3.8.2 in a version), and what is not code
_FLOAT_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_NOT_CODE = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\])*"', re.S)
FLT_BIG = 3.0e38      # below FLT_MAX (3.40e38): "no limit" (1e300) as a float
FLT_MIN = 1.17549435e-38     # the smallest normal float
# C99's double math functions, called as name( (not casadi_sq, not a member)
_MATH_CALL = re.compile(r"(?<![\w.>])(sin|cos|tan|asin|acos|atan|atan2|sinh|cosh|tanh|exp|log|"
                        r"log10|sqrt|fabs|pow|floor|ceil|fmod|fmin|fmax|erf|copysign|round|"
                        r"trunc|hypot|cbrt|expm1|log1p)\(")


def single_precision(text: str) -> str:
    """C text with every floating literal outside comments and strings made a float literal
    (an f suffix), so that build.real = "float" does no double arithmetic on any compiler, not
    only under -fsingle-precision-constant; a magnitude beyond FLT_MAX (the envelope's 1e300,
    "no limit") becomes FLT_BIG, a nonzero one below FLT_MIN (the 1e-300 that guard a division
    against 0/0) becomes FLT_MIN, which guards the same in float. The math calls become their
    float versions (sinf, sqrtf, ...; tgmath.h would do it, but newlib's is incomplete)."""
    def lit(m):
        x = float(m.group(1))
        if abs(x) > FLT_BIG:
            return f"{FLT_BIG:.1e}f"
        if 0 < abs(x) < FLT_MIN:
            return "1.17549435e-38f"
        return m.group(1) + "f"
    def code(t):
        return _MATH_CALL.sub(r"\1f(", _FLOAT_LITERAL.sub(lit, t))
    out, last = [], 0
    for m in _NOT_CODE.finditer(text):
        out.append(code(text[last:m.start()]))
        out.append(m.group(0))
        last = m.end()
    out.append(code(text[last:]))
    return "".join(out)


def comment(text) -> str:
    """Text for a C comment: refused if it could end the comment or hold odd characters
    (joint names come from the user's URDF)."""
    text = str(text)
    if "*/" in text or "/*" in text or not _SAFE_COMMENT.match(text):
        raise SpecError(f"a name to emit into C ({text!r}) contains characters that are not "
                        f"safe in a C comment; rename it in the URDF or spec")
    return text
