/* The vector kernels of harness/bench/stage_forms.py (docs/benchmarks.md "Stop 28"): the links'
 * W products the NE step's CasADi stages would hand over, timed by callgrind, not built into the
 * controller. NL links, the dependent joint DEP (-D at compile time); W row-major, 6 rows padded
 * to 12 columns (10 used), as the first stage would write it.
 *   k1: g2_j = W_j^T w_j (w_j = J_j e2), Y1_j = W_j^T u_j (u_j = S_dep seen from link j, j >= DEP),
 *       g1_j = Y1_j (E s);
 *   k2: F_j = W_j theta2_j, tau1 = sum_j Y1_j . theta1_j.
 * GCC / clang vector types: with plain loops gcc -O3 vectorised the row dot products badly. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define P (10 * NL)
typedef double v4 __attribute__((vector_size(32)));
typedef double v2 __attribute__((vector_size(16)));
typedef struct { double W[NL][6][12]; double w[NL][6]; double u[NL][6]; double Es; } kin;

static v4 ld(const double *p) { v4 v; memcpy(&v, p, sizeof v); return v; }
static void st(double *p, v4 v) { memcpy(p, &v, sizeof v); }
static void st2(double *p, v4 v) { v2 l = {v[0], v[1]}; memcpy(p, &l, sizeof l); }
static v4 bc(double x) { v4 v = {x, x, x, x}; return v; }

/* o = W^T x over 12 columns: a row times a broadcast coefficient, three FMAs a row */
static void wt(const double W[6][12], const double *x, v4 o[3])
{
    v4 h0 = {0}, h1 = {0}, h2 = {0};
    int r;
    for (r = 0; r < 6; ++r) {
        const v4 xr = bc(x[r]);
        h0 += ld(W[r]) * xr; h1 += ld(W[r] + 4) * xr; h2 += ld(W[r] + 8) * xr;
    }
    o[0] = h0; o[1] = h1; o[2] = h2;
}

static void put10(double *p, const v4 o[3], v4 scale)
{
    st(p, o[0] * scale); st(p + 4, o[1] * scale); st2(p + 8, o[2] * scale);
}

__attribute__((noinline)) void k1(const kin *restrict k, double *restrict g, double *restrict y1)
{
    const v4 one = bc(1.0), es = bc(k->Es);
    v4 o[3];
    int j;
    for (j = 0; j < NL; ++j) {
        wt(k->W[j], k->w[j], o);
        put10(g + P + 10 * j, o, one);
    }
    for (j = DEP; j < NL; ++j) {
        wt(k->W[j], k->u[j], o);
        put10(y1 + 10 * j, o, one);
        put10(g + 10 * j, o, es);
    }
}

/* four rows' dot products reduced together: [p0 . 1, p1 . 1, p2 . 1, p3 . 1] */
static v4 hsum4(v4 p0, v4 p1, v4 p2, v4 p3)
{
    const v4 a = __builtin_shufflevector(p0, p1, 0, 4, 2, 6) + __builtin_shufflevector(p0, p1, 1, 5, 3, 7);
    const v4 b = __builtin_shufflevector(p2, p3, 0, 4, 2, 6) + __builtin_shufflevector(p2, p3, 1, 5, 3, 7);
    return __builtin_shufflevector(a, b, 0, 1, 4, 5) + __builtin_shufflevector(a, b, 2, 3, 6, 7);
}

__attribute__((noinline)) void k2(const kin *restrict k, const double *restrict y1,
                                  const double *restrict theta, double *restrict F,
                                  double *restrict tau1)
{
    v4 t = {0};
    int j, r;
    for (j = 0; j < NL; ++j) {
        const double *th = theta + P + 10 * j;      /* reads 2 past the link: W's padding is 0 */
        const v4 t0 = ld(th), t1 = ld(th + 4), t2 = ld(th + 8);
        v4 p[6], c;
        for (r = 0; r < 6; ++r)
            p[r] = ld(k->W[j][r]) * t0 + ld(k->W[j][r] + 4) * t1 + ld(k->W[j][r] + 8) * t2;
        st(F + 6 * j, hsum4(p[0], p[1], p[2], p[3]));
        c = __builtin_shufflevector(p[4], p[5], 0, 4, 2, 6)
            + __builtin_shufflevector(p[4], p[5], 1, 5, 3, 7);
        st2(F + 6 * j + 4, c + __builtin_shufflevector(c, c, 2, 3, 0, 1));
    }
    for (j = DEP; j < NL; ++j) {
        const double *th = theta + 10 * j, *y = y1 + 10 * j;
        t += ld(y) * ld(th) + ld(y + 4) * ld(th + 4);
        t[0] += y[8] * th[8];
        t[1] += y[9] * th[9];
    }
    *tau1 = (t[0] + t[1]) + (t[2] + t[3]);
}

int main(int argc, char **argv)
{
    static kin k;
    static double g[2 * P + 4], y1[P + 4], theta[2 * P + 4], F[6 * NL + 4], tau1;
    double *x = (double *)&k, s = 0.0;
    int i, calls = argc > 1 ? atoi(argv[1]) : 1000;
    for (i = 0; i < (int)(sizeof k / sizeof(double)); ++i) x[i] = (i % 7) * 0.1;
    for (i = 0; i < 2 * P; ++i) theta[i] = 0.01 * i;
    for (i = 0; i < calls; ++i) {
        k1(&k, g, y1);
        k2(&k, y1, theta, F, &tau1);
        s += tau1 + F[3] + g[5];
        k.Es += 1e-9;
    }
    printf("%g\n", s);
    return 0;
}
