"""Constants of the generated C's sin/cos of the joint angles (templates/trig.c.j2): a Cody-Waite
split of pi/2 for the range reduction and the Taylor coefficients of sin and cos on
[-pi/4, pi/4], derived here (pi by Machin's formula in decimal arithmetic) so the C carries no
magic numbers of unknown origin.

Range reduction: x = k pi/2 + r, k the nearest integer to x 2/pi, r = ((x - k P1) - k P2) - k P3
with P1 + P2 + P3 = pi/2 to about 2^-110: P1 and P2 keep SPLIT_BITS significant bits, so k P1
and k P2 are exact for |k| < 2^(53 - SPLIT_BITS) (|x| < LIMIT keeps well inside). The Taylor
series to the terms TERMS leave a truncation error below 1e-19 on |r| <= pi/4 (the next term:
(pi/4)^19 / 19! = 8e-20 for sin, (pi/4)^20 / 20! = 3e-21 for cos), so the result is as accurate
as its rounding: about 1 ulp of libm's (tests/test_trig.py measures it).
"""
from __future__ import annotations

import math
from decimal import Decimal, getcontext
from fractions import Fraction

SPLIT_BITS = 33
LIMIT = 1e6             # |x| above it (no joint turns that far): libm's sin and cos instead
SIN_TERMS = 9           # x, x^3, ..., x^17
COS_TERMS = 10          # 1, x^2, ..., x^18


def _arctan_inv(n: int) -> Decimal:
    """arctan(1/n) by its series, at the decimal context's precision."""
    x = Decimal(1) / n
    x2, term, total, k = x * x, x, x, 1
    eps = Decimal(10) ** (-getcontext().prec)
    while abs(term) > eps:
        term *= -x2
        k += 2
        total += term / k
    return total


def half_pi() -> Decimal:
    """pi / 2 to 60 digits (Machin: pi = 16 arctan 1/5 - 4 arctan 1/239)."""
    getcontext().prec = 60
    return (16 * _arctan_inv(5) - 4 * _arctan_inv(239)) / 2


def _round_bits(x: Decimal, bits: int) -> float:
    """x rounded to `bits` significant bits (exactly representable as a double)."""
    e = math.frexp(float(x))[1]
    scale = Decimal(2) ** (bits - e)
    return float(Fraction(int((x * scale).to_integral_value()), 1) / Fraction(2) ** (bits - e))


def half_pi_parts() -> tuple[float, float, float]:
    """(P1, P2, P3): P1 + P2 + P3 = pi/2, P1 and P2 of SPLIT_BITS significant bits."""
    h = half_pi()
    p1 = _round_bits(h, SPLIT_BITS)
    p2 = _round_bits(h - Decimal(p1), SPLIT_BITS)
    p3 = float(h - Decimal(p1) - Decimal(p2))
    return p1, p2, p3


def two_over_pi() -> float:
    return float(1 / half_pi())


def taylor() -> tuple[list[float], list[float]]:
    """(sin coefficients of x^3, x^5, ..., cos coefficients of x^4, x^6, ...), each (-1)^j / k!
    correctly rounded; the leading x and 1 - x^2 / 2 are the C's."""
    sin = [float(Fraction((-1) ** j, math.factorial(2 * j + 1))) for j in range(1, SIN_TERMS)]
    cos = [float(Fraction((-1) ** j, math.factorial(2 * j))) for j in range(2, COS_TERMS)]
    return sin, cos


def context(nq: int) -> dict:
    """The constants as templates/trig.c.j2 reads them, for nq angles (lanes: nq padded to a
    multiple of 4, whole AVX2 vectors of doubles)."""
    p1, p2, p3 = half_pi_parts()
    sin, cos = taylor()
    return {"p1": p1, "p2": p2, "p3": p3, "two_over_pi": two_over_pi(), "sin": sin, "cos": cos,
            "limit": LIMIT, "lanes": -(-nq // 4) * 4}
