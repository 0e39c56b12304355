#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
/* Times the exported controller of an actuated vehicle in a plain C loop:
 * the law (auvsym_controller_eval) and then the allocation of its tau
 * (auvsym_controller_allocate), and each alone.
 *
 *   bench_allocation N REPEATS SCALE
 *
 * 1024 seeded inputs cycled; SCALE (N) scales the allocated forces: small,
 * they are inside the actuators' limits (the allocation's fast branch),
 * large, most saturate (its active-set iterations run). One line per
 * repeat: "law ns, allocation ns, both ns, fraction saturated". */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "auvsym_controller_api.h"
#include "bench_common.h"

#define N_INPUTS 1024

int main(int argc, char** argv) {
    static auvsym_controller_input in[N_INPUTS];
    static auvsym_controller_allocation_input ain[N_INPUTS];
    auvsym_controller_output out;
    auvsym_controller_allocation_output aout;
    long n, repeats, r, i;
    double scale, sink = 0.0;
    int k, saturated = 0;
    if (argc != 4) {
        fprintf(stderr, "usage: %s N REPEATS SCALE\n", argv[0]);
        return 2;
    }
    n = atol(argv[1]);
    repeats = atol(argv[2]);
    scale = atof(argv[3]);
    for (k = 0; k < N_INPUTS; ++k) {
        int j;
        fill(in[k].eta, 6, 1.0);
        fill(in[k].nu, 6, 0.3);
        fill(in[k].consensus, 3, 0.2);
        fill(in[k].consensus_rate, 3, 0.0);
        fill(in[k].ref, 9, 1.0);
        fill(in[k].att_ref, 9, 0.1);
        fill(in[k].offset, 3, 2.0);
        for (j = 0; j < 6; ++j) {
            in[k].gains[j] = auvsym_controller_scenario_gains[j];
        }
        for (j = 0; j < 6; ++j) {
            ain[k].nu[j] = in[k].nu[j];
        }
        fill(ain[k].tau_q, 6, scale);
        if (auvsym_controller_allocate(&ain[k], &aout) > 7) {
            return 3;
        }
        for (j = 0; j < AUVSYM_CONTROLLER_N_ACTUATORS; ++j) {
            if (aout.saturated[j] != 0.0) {
                ++saturated;
                break;
            }
        }
    }
    for (r = 0; r < repeats; ++r) {
        double t0, t1, t2, t3;
        t0 = now_ns();
        for (i = 0; i < n; ++i) {
            auvsym_controller_eval(&in[i % N_INPUTS], &out);
            sink += out.tau[0];
        }
        t1 = now_ns();
        for (i = 0; i < n; ++i) {
            auvsym_controller_allocate(&ain[i % N_INPUTS], &aout);
            sink += aout.u[0];
        }
        t2 = now_ns();
        for (i = 0; i < n; ++i) {
            auvsym_controller_allocation_input a;
            int j;
            auvsym_controller_eval(&in[i % N_INPUTS], &out);
            for (j = 0; j < 6; ++j) {
                a.nu[j] = in[i % N_INPUTS].nu[j];
                a.tau_q[j] = ain[i % N_INPUTS].tau_q[j];
            }
            auvsym_controller_allocate(&a, &aout);
            sink += aout.u[0] + out.tau[0];
        }
        t3 = now_ns();
        printf("%.1f %.1f %.1f %.4f\n", (t1 - t0) / n, (t2 - t1) / n, (t3 - t2) / n, (double)saturated / N_INPUTS);
    }
    return sink == 12345.678 ? 1 : 0;
}
