/* bench_driver: the generic C timing driver of `ahc bench` (harness/bench/run.py).
 *
 * One source serves every generated controller: compile it with -DAHC_NAME=<name> and
 * -I<generated dir>, and link it with lib<name>.a. Token pasting turns AHC(_step) into
 * <name>_step, and the header <name>.h is included by a computed #include.
 *
 * Usage:
 *   bench_driver check STATES               every state once; JSON: status counts, checksum
 *   bench_driver time STATES REPEATS MS     JSON: ns a step (median/min/max of REPEATS blocks)
 *   bench_driver bandwidth MBYTES REPEATS   JSON: stream-read and memcpy bandwidth, GB/s
 *
 * Compiled with -DAHC_PLUGIN -shared instead, it is the plugin that the Pinocchio peer loads for
 * its `paired` command (harness/bench/peer): no main, and three entry points, so that our step
 * and Pinocchio's alternate block by block in one process:
 *   ahc_plugin_open(STATES)   read the states (0, or it exits with the message as above)
 *   ahc_plugin_block(CALLS)   ns a call of CALLS steps cycled over the states, as `time` does
 *   ahc_plugin_nonzero()      the non-zero statuses so far
 *   ahc_plugin_checksum()     the torques summed so far (the peer prints it: the work is used)
 *
 * STATES (written by harness/bench.py write_states): int64 magic "AHCB", N, nq, nc, nref,
 * walk (1: pass ref = NULL, the embedded table's next sample; le-desired), 0, 0; then float64
 * q (N x nq), dq (N x nq), force (N x nc), ref (N x nref), row-major.
 *
 * What is timed: one full NAME_step (torque and adaptation update, with its checks) per call,
 * cycled over the N pre-generated states. The state is re-initialised (NAME_init, estimates back
 * to the spec's theta0) at the start of every cycle over the states, and whenever the walked
 * table ends, so the estimates cannot drift over millions of calls; that costs one init per N
 * calls and is included. Every call's status is counted (a non-zero one is a bug in the states)
 * and one torque a call is summed into a checksum that is printed, so the work cannot be
 * optimised away.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef AHC_NAME
#error "compile with -DAHC_NAME=<controller name>"
#endif
#define AHC_CAT_(a, b) a##b
#define AHC_CAT(a, b) AHC_CAT_(a, b)
#define AHC(suffix) AHC_CAT(AHC_NAME, suffix)
#define AHC_STR_(x) #x
#define AHC_STR(x) AHC_STR_(x)
#define AHC_HEADER(name) AHC_STR_(name.h)
#include AHC_HEADER(AHC_NAME)

#define STATES_MAGIC 0x42484341LL /* "AHCB" */
#define MAX_REPEATS 1000

typedef AHC(_state) state_t;

typedef struct {
    long n;
    int walk;
    double *q, *dq, *force, *ref;
} states_t;

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}

static void die(const char *msg)
{
    fprintf(stderr, "bench_driver: %s\n", msg);
    exit(1);
}

static double *read_block(FILE *f, long count)
{
    double *x = malloc((size_t)(count > 0 ? count : 1) * sizeof(double));
    if (x == NULL) die("out of memory");
    if (count > 0 && fread(x, sizeof(double), (size_t)count, f) != (size_t)count) {
        die("states file truncated");
    }
    return x;
}

static states_t read_states(const char *path)
{
    states_t s;
    int64_t head[8];
    FILE *f = fopen(path, "rb");
    if (f == NULL) die("cannot open the states file");
    if (fread(head, sizeof(int64_t), 8, f) != 8 || head[0] != STATES_MAGIC) {
        die("not a states file");
    }
    if (head[1] < 1 || head[2] != AHC(_NQ) || head[3] != AHC(_NC) || head[4] != AHC(_NREF)) {
        die("the states file's sizes do not match this controller");
    }
    s.n = (long)head[1];
    s.walk = (int)head[5];
    s.q = read_block(f, s.n * AHC(_NQ));
    s.dq = read_block(f, s.n * AHC(_NQ));
    s.force = read_block(f, s.n * AHC(_NC));
    s.ref = read_block(f, s.n * AHC(_NREF));
    fclose(f);
    return s;
}

/* `calls` steps cycled over the states; returns ns a call; counts bad statuses into *bad. */
static double block(state_t *st, const states_t *s, long calls, long *bad, double *sink)
{
    double tau[AHC(_NQ)];
    double acc = 0.0, t0, t1;
    long k, i = 0;
    t0 = now_ns();
    for (k = 0; k < calls; ++k) {
        const double *ref = s->walk ? NULL : s->ref + i * AHC(_NREF);
        int status;
        if (i == 0 || st->sample >= AHC(_TRAJ_STEPS)) {
            if (AHC(_init)(st, NULL) != 0) die("init failed");
        }
        status = AHC(_step)(st, s->q + i * AHC(_NQ), s->dq + i * AHC(_NQ),
                            s->force + i * AHC(_NC), ref, tau);
        *bad += status != 0;
        acc += tau[k % AHC(_NQ)];
        if (++i == s->n) i = 0;
    }
    t1 = now_ns();
    *sink += acc;
    return (t1 - t0) / (double)calls;
}

#ifdef AHC_PLUGIN
#define AHC_EXPORT __attribute__((visibility("default")))
AHC_EXPORT int ahc_plugin_open(const char *path);
AHC_EXPORT double ahc_plugin_block(long calls);
AHC_EXPORT long ahc_plugin_nonzero(void);
AHC_EXPORT double ahc_plugin_checksum(void);
static states_t plugin_states;
static state_t plugin_state;
static long plugin_bad;
static double plugin_sink;

AHC_EXPORT int ahc_plugin_open(const char *path)
{
    plugin_states = read_states(path);
    return 0;
}

AHC_EXPORT double ahc_plugin_block(long calls)
{
    return block(&plugin_state, &plugin_states, calls, &plugin_bad, &plugin_sink);
}

AHC_EXPORT long ahc_plugin_nonzero(void)
{
    return plugin_bad;
}

AHC_EXPORT double ahc_plugin_checksum(void)
{
    return plugin_sink;
}
#else
static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof(double), cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static int cmd_check(const states_t *s)
{
    static state_t st;
    double tau[AHC(_NQ)];
    double sink = 0.0;
    long i, counts[16] = {0}, other = 0, bad = 0;
    int j;
    for (i = 0; i < s->n; ++i) {
        const double *ref = s->walk ? NULL : s->ref + i * AHC(_NREF);
        int status;
        if (i == 0 || st.sample >= AHC(_TRAJ_STEPS)) {
            if (AHC(_init)(&st, NULL) != 0) die("init failed");
        }
        status = AHC(_step)(&st, s->q + i * AHC(_NQ), s->dq + i * AHC(_NQ),
                            s->force + i * AHC(_NC), ref, tau);
        bad += status != 0;
        if (status <= 0 && status > -16) counts[-status] += 1; else other += 1;
        for (j = 0; j < AHC(_NQ); ++j) sink += tau[j];
    }
    printf("{\"name\": \"%s\", \"steps\": %ld, \"nonzero\": %ld, \"statuses\": {", AHC_STR(AHC_NAME),
           s->n, bad);
    for (j = 0; j < 16; ++j) printf("%s\"%d\": %ld", j ? ", " : "", -j, counts[j]);
    printf(", \"other\": %ld}, \"checksum\": %.17g}\n", other, sink);
    return 0;
}

static int cmd_time(const states_t *s, int repeats, double target_ms)
{
    static state_t st;
    double ns[MAX_REPEATS], sorted[MAX_REPEATS], sink = 0.0, probe_ns, lo, hi;
    long calls, bad = 0, warm_bad = 0;
    int r;
    if (repeats < 1 || repeats > MAX_REPEATS) die("repeats must be in 1..1000");
    /* warm-up (caches, branch predictors, CPU clock), then size a block to about target_ms */
    block(&st, s, s->n > 2000 ? s->n : 2000, &warm_bad, &sink);
    probe_ns = block(&st, s, s->n > 2000 ? s->n : 2000, &warm_bad, &sink);
    calls = (long)(target_ms * 1e6 / (probe_ns > 1.0 ? probe_ns : 1.0));
    if (calls < s->n) calls = s->n;
    for (r = 0; r < repeats; ++r) ns[r] = block(&st, s, calls, &bad, &sink);
    memcpy(sorted, ns, sizeof(double) * (size_t)repeats);
    lo = hi = ns[0];
    for (r = 1; r < repeats; ++r) {
        if (ns[r] < lo) lo = ns[r];
        if (ns[r] > hi) hi = ns[r];
    }
    printf("{\"ns_per_call_median\": %.3f, \"ns_per_call_min\": %.3f, \"ns_per_call_max\": %.3f, "
           "\"repeats\": %d, \"calls_per_repeat\": %ld, \"states\": %ld, \"nonzero\": %ld, "
           "\"state_bytes\": %lu, \"checksum\": %.17g, \"blocks\": [",
           median(sorted, repeats), lo, hi, repeats, calls, s->n, bad + warm_bad,
           (unsigned long)AHC(_state_size)(), sink);
    for (r = 0; r < repeats; ++r) printf("%s%.3f", r ? ", " : "", ns[r]);
    printf("]}\n");
    return 0;
}

/* Stream-read (sum, 8 accumulators) and memcpy over a buffer of `mbytes` MB: the bandwidth that
 * bounds streaming an le-desired table from memory. GB/s counts the bytes read. */
static int cmd_bandwidth(long mbytes, int repeats)
{
    size_t n = (size_t)mbytes * 1000000 / sizeof(double), i;
    double *a = malloc(n * sizeof(double)), *b = malloc(n * sizeof(double));
    double read_gbs[MAX_REPEATS], copy_gbs[MAX_REPEATS], sink = 0.0;
    int r;
    if (a == NULL || b == NULL) die("out of memory");
    if (repeats < 1 || repeats > MAX_REPEATS) die("repeats must be in 1..1000");
    for (i = 0; i < n; ++i) a[i] = b[i] = (double)(i & 1023);
    for (r = 0; r < repeats; ++r) {
        double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0}, t0, t1;
        int j;
        t0 = now_ns();
        for (i = 0; i + 8 <= n; i += 8) {
            for (j = 0; j < 8; ++j) acc[j] += a[i + (size_t)j];
        }
        t1 = now_ns();
        for (j = 0; j < 8; ++j) sink += acc[j];
        read_gbs[r] = (double)(n * sizeof(double)) / (t1 - t0);
        t0 = now_ns();
        memcpy(b, a, n * sizeof(double));
        t1 = now_ns();
        sink += b[(size_t)r % n];
        copy_gbs[r] = (double)(n * sizeof(double)) / (t1 - t0);
    }
    printf("{\"mbytes\": %ld, \"repeats\": %d, \"read_gb_per_s_median\": %.3f, "
           "\"copy_gb_per_s_median\": %.3f, \"checksum\": %.17g}\n", mbytes, repeats,
           median(read_gbs, repeats), median(copy_gbs, repeats), sink);
    free(a);
    free(b);
    return 0;
}

int main(int argc, char **argv)
{
    const char *cmd = argc > 1 ? argv[1] : "";
    if (strcmp(cmd, "check") == 0 && argc == 3) {
        states_t s = read_states(argv[2]);
        return cmd_check(&s);
    }
    if (strcmp(cmd, "time") == 0 && argc == 5) {
        states_t s = read_states(argv[2]);
        return cmd_time(&s, atoi(argv[3]), atof(argv[4]));
    }
    if (strcmp(cmd, "bandwidth") == 0 && argc == 4) {
        return cmd_bandwidth(atol(argv[2]), atoi(argv[3]));
    }
    fprintf(stderr, "usage: %s check STATES | time STATES REPEATS TARGET_MS | "
            "bandwidth MBYTES REPEATS\n", argv[0]);
    return 2;
}
#endif
