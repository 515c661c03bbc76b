"""The generated C's sin and cos of the joint angles (templates/trig.c.j2, constants from
codegen.emit.trig) against libm, at both build profiles: within 2.3e-16 (about 1 ulp of 1) on angles
from multiples of pi/2 up to 2e6 rad (past LIMIT, where libm's are used), and the constants'
derivation (P1 + P2 + P3 = pi/2, P1 and P2 short enough that k P1 and k P2 are exact)."""
from __future__ import annotations

import math
import subprocess
from fractions import Fraction

import pytest

from codegen.emit import render, trig
from codegen.toolchain import BUILD_PROFILES
from harness.compiled.build import WARNINGS

MAIN = r"""
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
%s
#define NQ 63      /* not a multiple of 4: the padded lanes are exercised */
int main(void)
{
    double x[64], s[64], c[64], es = 0.0, ec = 0.0;
    int i, j;
    srand(1);
    for (j = 0; j < 4000; ++j) {
        double scale = (j %% 4 == 0) ? 4.0 : (j %% 4 == 1) ? 40.0 : (j %% 4 == 2) ? 2000.0 : 2e6;
        for (i = 0; i < 64; ++i) x[i] = (2.0 * rand() / (double)RAND_MAX - 1.0) * scale;
        if (j == 0) {
            for (i = 0; i < 16; ++i) x[i] = (i - 8) * 1.5707963267948966;   /* quadrant edges */
        }
        t_sincos(x, s, c);
        for (i = 0; i < NQ; ++i) {
            double ds = fabs(s[i] - sin(x[i])), dc = fabs(c[i] - cos(x[i]));
            if (ds > es) es = ds;
            if (dc > ec) ec = dc;
        }
    }
    printf("%%.17g %%.17g\n", es, ec);
    return 0;
}
"""


@pytest.mark.parametrize("profile", list(BUILD_PROFILES))
def test_sincos_matches_libm(profile, tmp_path):
    src = render.environment().get_template("trig.c.j2").render(name="t", nq=63,
                                                               trig=trig.context(63),
                                                               real="double")
    (tmp_path / "t.c").write_text(MAIN % src)
    subprocess.run(["gcc", *WARNINGS, *BUILD_PROFILES[profile], str(tmp_path / "t.c"), "-o",
                    str(tmp_path / "t"), "-lm"], check=True, capture_output=True, text=True)
    es, ec = map(float, subprocess.run([str(tmp_path / "t")], capture_output=True, text=True,
                                       check=True).stdout.split())
    assert es <= 2.3e-16 and ec <= 2.3e-16, (es, ec)


def test_lanes_pad_to_whole_vectors():
    assert [trig.context(n)["lanes"] for n in (1, 4, 6, 7, 8, 9)] == [4, 4, 8, 8, 8, 12]


def test_constants():
    p1, p2, p3 = trig.half_pi_parts()
    exact = Fraction(p1) + Fraction(p2) + Fraction(p3)
    assert abs(float(exact - Fraction(trig.half_pi())) / (math.pi / 2)) < 1e-30
    assert abs(sum((p1, p2, p3)) - math.pi / 2) <= 2.3e-16
    for p in (p1, p2):         # SPLIT_BITS significant bits: k p exact for |k| < 2^20
        m = Fraction(p) / Fraction(2) ** (math.frexp(p)[1] - trig.SPLIT_BITS)
        assert m.denominator == 1
    assert trig.LIMIT * 2 / math.pi < 2 ** (53 - trig.SPLIT_BITS)
    sin, cos = trig.taylor()
    assert sin[0] == -1 / 6 and cos[0] == 1 / 24
