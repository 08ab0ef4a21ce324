/* Times DAQP's C code on the learner's H-step QPs, as a control loop would call it: per state,
 * daqp_update_ldp with the new f and b (DAQP's v = R^-T f and d = b - M v, the counterpart of our
 * u0 and h) and daqp_solve, warm from the previous state's working set, timed together with
 * clock_gettime; DAQP's own timer (solve_time, which covers daqp_solve's iteration only) is
 * reported beside it. Built by scripts/daqp_c_build.sh and run by scripts/horizon_daqp.sh; the
 * input is a `controller eval --dump-qps` file in the text form that
 * `scripts/horizon_daqp.py --text=OUT` writes:
 *
 *   q g states
 *   P (q*q)  A (g*q)  lo (q)  hi (q)
 *   per state: f (q) b (g) u (q)       (u: our plan, for the agreement check)
 *
 * Usage: daqp_bench FILE PASSES. Prints one JSON line. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "api.h"
#include "daqp.h"
#include "types.h"
#include "utils.h"

static double *read_doubles(FILE *in, long count) {
    double *v = malloc(sizeof(double) * (count > 0 ? count : 1));
    for (long i = 0; i < count; i++) {
        if (fscanf(in, "%lf", &v[i]) != 1) {
            fprintf(stderr, "daqp_bench: the input ends after %ld of %ld numbers\n", i, count);
            exit(2);
        }
    }
    return v;
}

static int compare(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double pct(double *sorted, long n, double q) { return sorted[(long)llround((n - 1) * q)]; }

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: daqp_bench FILE PASSES\n");
        return 2;
    }
    FILE *in = fopen(argv[1], "r");
    if (!in) {
        perror(argv[1]);
        return 2;
    }
    int passes = atoi(argv[2]);
    int q, g;
    long states;
    if (fscanf(in, "%d %d %ld", &q, &g, &states) != 3 || q <= 0 || g < 0 || states <= 0 || passes <= 0) {
        fprintf(stderr, "daqp_bench: %s: a bad header, or PASSES not a positive number\n", argv[1]);
        return 2;
    }
    int m = q + g;
    double *P = read_doubles(in, (long)q * q), *A = read_doubles(in, (long)g * q);
    double *lo = read_doubles(in, q), *hi = read_doubles(in, q);
    double *data = read_doubles(in, states * (2L * q + g));
    fclose(in);

    /* DAQP's layout: the first q constraints are simple bounds on U, the rest the rows of A. */
    double *f = calloc(q, sizeof(double)), *bupper = calloc(m, sizeof(double)),
           *blower = calloc(m, sizeof(double));
    int *sense = calloc(m, sizeof(int));
    for (int i = 0; i < q; i++) {
        bupper[i] = hi[i];
        blower[i] = lo[i];
    }
    for (int j = 0; j < g; j++) blower[q + j] = -DAQP_INF;
    memcpy(f, data, sizeof(double) * q);
    memcpy(bupper + q, data + q, sizeof(double) * g);

    DAQPProblem qp = {q, m, q, P, f, A, bupper, blower, sense, NULL, 0, 0};
    DAQPWorkspace *work = calloc(1, sizeof(DAQPWorkspace));
    double setup_time;
    allocate_daqp_settings(work);
    if (setup_daqp(&qp, work, &setup_time) < 0) {
        fprintf(stderr, "daqp_bench: setup_daqp failed\n");
        return 1;
    }
    double *x = calloc(q, sizeof(double)), *lam = calloc(m, sizeof(double));
    DAQPResult res;
    res.x = x;
    res.lam = lam;

    long total = states * passes;
    double *wall = malloc(sizeof(double) * total), *own = malloc(sizeof(double) * total);
    double worst = 0.0;
    for (int rep = 0; rep < passes; rep++) {
        for (long k = 0; k < states; k++) {
            const double *row = data + k * (2L * q + g);
            memcpy(f, row, sizeof(double) * q);
            memcpy(bupper + q, row + q, sizeof(double) * g);
            double t0 = now_ns();
            daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, work, &qp);
            daqp_solve(&res, work);
            double t1 = now_ns();
            if (res.exitflag != 1) {
                fprintf(stderr, "daqp_bench: state %ld: exit flag %d\n", k, res.exitflag);
                return 1;
            }
            wall[rep * states + k] = t1 - t0;
            own[rep * states + k] = res.solve_time * 1e9;
            if (rep == 0) {
                for (int i = 0; i < q; i++) worst = fmax(worst, fabs(x[i] - row[q + g + i]));
            }
        }
    }
    qsort(wall, total, sizeof(double), compare);
    qsort(own, total, sizeof(double), compare);
    printf("{\"file\":\"%s\",\"q\":%d,\"general_rows\":%d,\"states\":%ld,\"passes\":%d,"
           "\"update_and_solve_p50_ns\":%.0f,\"update_and_solve_p99_ns\":%.0f,"
           "\"solve_time_p50_ns\":%.0f,\"solve_time_p99_ns\":%.0f,\"max_plan_difference\":%.3e}\n",
           argv[1], q, g, states, passes, pct(wall, total, 0.5), pct(wall, total, 0.99), pct(own, total, 0.5),
           pct(own, total, 0.99), worst);
    return 0;
}
