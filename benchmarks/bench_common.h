/* What the C benchmarks share: a monotonic clock and a seeded uniform generator. */
#ifndef AUVSYM_BENCH_COMMON_H
#define AUVSYM_BENCH_COMMON_H

#include <stdint.h>
#include <time.h>

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static uint64_t lcg_state = 0x2545F4914F6CDD1DULL;

static double uniform(double lo, double hi) { /* Knuth's MMIX LCG, top 53 bits */
    lcg_state = lcg_state * 6364136223846793005ULL + 1442695040888963407ULL;
    return lo + (hi - lo) * (double)(lcg_state >> 11) * (1.0 / 9007199254740992.0);
}

static void fill(double* x, int n, double scale) {
    int i;
    for (i = 0; i < n; ++i) {
        x[i] = uniform(-scale, scale);
    }
}

#endif
