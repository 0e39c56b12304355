#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
/* Times the generated controller in a plain C loop (no Python):
 * bench_controller N REPEATS -> one line per repeat: nanoseconds per call. */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "auvsym_controller_api.h"

int main(int argc, char** argv) {
    long n = argc > 1 ? atol(argv[1]) : 200000;
    int repeats = argc > 2 ? atoi(argv[2]) : 5;
    int r;
    long k;
    double sink = 0.0;
    auvsym_controller_input in = {{10, -12, 10, 0.1, 0.2, 0.3}, {0.5, 0.1, 0.1, 0.01, 0.02, 0.03},
                                  {0.1, 0.2, 0.3}, {0, 0, 0}, {0, 0, 0, 1, 0, 0.05, 0, 0, 0},
                                  {0, 0, 0.1, 0, 0, 0.025, 0, 0, 0}, {10, 10, 0},
                                  {0.5, 1, 1000, 0.05, 0.2, 0.02}};
    auvsym_controller_output out;
    for (r = 0; r < repeats; ++r) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (k = 0; k < n; ++k) {
            in.nu[0] = 0.5 + 1e-7 * (double)(k % 1000); /* vary the input: no constant folding */
            auvsym_controller_eval(&in, &out);
            sink += out.tau[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        printf("%.3f\n", ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / (double)n);
    }
    fprintf(stderr, "checksum %g\n", sink);
    return 0;
}
