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
    vals = [real(v, single) for v in np.asarray(values, dtype=float).reshape(-1)]
    if not vals:
        return "0"
    rows = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
    return ",\n    ".join(rows)


def comment(text) -> str:
    """Text for a C comment: refused if it could end the comment or hold odd characters
    (joint names come from the user's URDF)."""
    text = str(text)
    if "*/" in text or "/*" in text or not _SAFE_COMMENT.match(text):
        raise SpecError(f"a name to emit into C ({text!r}) contains characters that are not "
                        f"safe in a C comment; rename it in the URDF or spec")
    return text
