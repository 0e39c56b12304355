#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
/* Times the generated controller in a plain C loop (no Python).
 *
 *   bench_controller N REPEATS          one fixed input, N calls per repeat:
 *                                       one line per repeat, ns per call
 *   bench_controller N REPEATS varied   1024 seeded inputs spread over the
 *                                       operating range (delta over [0, 1/x*)),
 *                                       cycled: one line per repeat, ns per
 *                                       call; then "worst": the slowest
 *                                       input, each timed as the fastest of 5
 *                                       batches of N/5120 calls, one per pass
 *
 * The timing of libm's tanh/exp/log depends a little on the argument, so the
 * varied mode is the one to read for a worst case. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "auvsym_controller_api.h"
#include "bench_common.h"

#define N_INPUTS 1024

static void varied_inputs(auvsym_controller_input* in) {
    int k;
    for (k = 0; k < N_INPUTS; ++k) {
        fill(in[k].eta, 6, 20.0);
        in[k].eta[3] = uniform(-3.1, 3.1);
        in[k].eta[4] = uniform(-1.4, 1.4);
        in[k].eta[5] = uniform(-3.1, 3.1);
        fill(in[k].nu, 6, 2.0);
        fill(in[k].consensus, 3, 5.0);
        fill(in[k].consensus_rate, 3, 1.0);
        fill(in[k].ref, 9, 10.0);
        fill(in[k].att_ref, 9, 1.0);
        in[k].att_ref[1] = uniform(-1.4, 1.4);
        fill(in[k].offset, 3, 10.0);
        in[k].gains[AUVSYM_CONTROLLER_GAIN_K_E1] = uniform(0.1, 2.0);
        in[k].gains[AUVSYM_CONTROLLER_GAIN_K_E2] = uniform(0.1, 2.0);
        in[k].gains[AUVSYM_CONTROLLER_GAIN_K_EV] = uniform(1.0, 2000.0);
        in[k].gains[AUVSYM_CONTROLLER_GAIN_EPSILON] = uniform(0.01, 1.0);
        in[k].gains[AUVSYM_CONTROLLER_GAIN_DELTA] = uniform(0.0, 0.8335);
        in[k].gains[AUVSYM_CONTROLLER_GAIN_TAU_MIN] = uniform(0.0, 0.1);
    }
}

int main(int argc, char** argv) {
    long n = argc > 1 ? atol(argv[1]) : 200000;
    int repeats = argc > 2 ? atoi(argv[2]) : 5;
    int varied = argc > 3 && strcmp(argv[3], "varied") == 0;
    int r, bad = 0;
    long k;
    double sink = 0.0;
    static auvsym_controller_input table[N_INPUTS];
    auvsym_controller_input in = {{10, -12, 10, 0.1, 0.2, 0.3}, {0.5, 0.1, 0.1, 0.01, 0.02, 0.03},
                                  {0.1, 0.2, 0.3}, {0, 0, 0}, {0, 0, 0, 1, 0, 0.05, 0, 0, 0},
                                  {0, 0, 0.1, 0, 0, 0.025, 0, 0, 0}, {10, 10, 0},
                                  {0.5, 1, 1000, 0.05, 0.2, 0.02}};
    auvsym_controller_output out;
    if (varied) {
        varied_inputs(table);
    }
    for (r = 0; r < repeats; ++r) {
        double a = now_ns();
        for (k = 0; k < n; ++k) {
            if (varied) {
                bad += auvsym_controller_eval(&table[k % N_INPUTS], &out) != AUVSYM_CONTROLLER_OK;
            } else {
                in.nu[0] = 0.5 + 1e-7 * (double)(k % 1000); /* vary the input: no constant folding */
                bad += auvsym_controller_eval(&in, &out) != AUVSYM_CONTROLLER_OK;
            }
            sink += out.tau[0];
        }
        printf("%.3f\n", (now_ns() - a) / (double)n);
    }
    if (varied) {
        /* per input, the fastest of 5 batches taken in 5 separate passes over
           the table: a preemption or an interrupt inflates one batch, not the
           figure; then the slowest input */
        static double best[N_INPUTS];
        long per = n / N_INPUTS / 5 > 10 ? n / N_INPUTS / 5 : 10;
        double worst = 0.0;
        int i, pass;
        for (i = 0; i < N_INPUTS; ++i) {
            best[i] = 1e300;
        }
        for (pass = 0; pass < 5; ++pass) {
            for (i = 0; i < N_INPUTS; ++i) {
                double a = now_ns(), t;
                for (k = 0; k < per; ++k) {
                    bad += auvsym_controller_eval(&table[i], &out) != AUVSYM_CONTROLLER_OK;
                    sink += out.tau[0];
                }
                t = (now_ns() - a) / (double)per;
                best[i] = t < best[i] ? t : best[i];
            }
        }
        for (i = 0; i < N_INPUTS; ++i) {
            worst = best[i] > worst ? best[i] : worst;
        }
        printf("worst %.3f\n", worst);
    }
    fprintf(stderr, "checksum %g, %d calls not OK\n", sink, bad);
    return bad != 0;
}
