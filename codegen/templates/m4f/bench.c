/* bench.c -- the @PREFIX@ controller on a Cortex-M4F, no heap, no printf
 * (auvsym @AUVSYM_VERSION@).
 *
 * For each row of m4f_bench_inputs.h (float bit patterns, the same rows as
 * m4f_inputs.csv) it calls @PREFIX@_eval, reads SysTick around the call and
 * prints through semihosting: "R row status ticks" and the 18 outputs
 * (tau, e_v, alpha) as bit patterns of @PREFIX@_real in hex; with actuators, "A row
 * status ticks" and @PREFIX@_allocate's u, tau_applied, saturated and
 * residual; "F row 0 ticks" times the generated function @PREFIX@ alone, without
 * the API's checks, on the same inputs. "C n ticks" calibrates the tick: a loop of exactly 2 n
 * instructions. "S bytes" is the deepest stack one controller call used
 * (the stack painted with a pattern before, scanned after), "SA" the
 * allocation's. It exits 1 if any status is not OK. */
#include <stdint.h>
#include <string.h>

#include "@PREFIX@.h"
#include "@PREFIX@_api.h"
#include "m4f_bench_inputs.h"

#define SYST_CSR (*(volatile uint32_t*)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t*)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t*)0xE000E018u)
#define PAINT 0xA5C3E1F0u
#define PAINT_WORDS 8192u /* 32 KiB below the caller's stack pointer */

void semihost_write0(const char* text);

static char line[2048];

static char* put_text(char* p, const char* s) {
    while (*s != '\0') {
        *p++ = *s++;
    }
    return p;
}

static char* put_uint(char* p, uint32_t v) {
    char digits[10];
    int n = 0;
    do {
        digits[n++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n > 0) {
        *p++ = digits[--n];
    }
    return p;
}

static char* put_reals(char* p, const @PREFIX@_real* x, int n) {
    static const char hex[] = "0123456789abcdef";
    int i, k;
    for (i = 0; i < n; ++i) { /* the real's bit pattern, most significant byte first (little-endian) */
        unsigned char b[sizeof(@PREFIX@_real)];
        memcpy(b, &x[i], sizeof b);
        *p++ = ' ';
        for (k = (int)sizeof b - 1; k >= 0; --k) {
            *p++ = hex[b[k] >> 4];
            *p++ = hex[b[k] & 0xFu];
        }
    }
    return p;
}

static void emit(char* end) {
    *end++ = '\n';
    *end = '\0';
    semihost_write0(line);
}

static uint32_t elapsed(uint32_t start, uint32_t end) {
    return (start - end) & 0xFFFFFFu; /* SysTick counts down, 24 bits */
}

__attribute__((noinline)) static void counted_loop(uint32_t n) {
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
}

static uint32_t* stack_pointer(void) {
    uint32_t* sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

static uint32_t* paint(void) {
    uint32_t* top = stack_pointer() - 16; /* clear of this frame */
    uint32_t i;
    for (i = 1; i <= PAINT_WORDS; ++i) {
        top[-(int32_t)i] = PAINT;
    }
    return top;
}

static uint32_t used(const uint32_t* top) {
    uint32_t i;
    for (i = PAINT_WORDS; i >= 1; --i) {
        if (top[-(int32_t)i] != PAINT) {
            return 4u * i;
        }
    }
    return 0u;
}

static void copy_in(@PREFIX@_real* dst, const float* src, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        dst[i] = (@PREFIX@_real)src[i];
    }
}

static void load_row(@PREFIX@_input* in, const uint32_t* row) {
    /* the 8 inputs in SPEC section 6 order */
    @PREFIX@_real* const field[8] = {in->eta, in->nu, in->consensus, in->consensus_rate, in->ref, in->att_ref,
                                     in->offset, in->gains};
    static const int size[8] = {6, 6, 3, 3, 9, 9, 3, 6};
    float v[45];
    int k, at = 0;
    memcpy(v, row, sizeof v);
    for (k = 0; k < 8; ++k) {
        copy_in(field[k], v + at, size[k]);
        at += size[k];
    }
}

/* "TAG row status ticks": the head of one call's line */
static char* head(const char* tag, uint32_t r, int status, uint32_t ticks) {
    char* p = put_text(line, tag);
    p = put_uint(p, r);
    p = put_text(p, " ");
    p = put_uint(p, (uint32_t)status);
    p = put_text(p, " ");
    return put_uint(p, ticks);
}

int main(void) {
    int failures = 0;
    uint32_t r, t0, t1, n;
    uint32_t deepest = 0u, deepest_alloc = 0u;
    char* p;

    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    for (n = 10000u; n <= 40000u; n *= 2u) {
        t0 = SYST_CVR;
        counted_loop(n);
        t1 = SYST_CVR;
        p = put_text(line, "C ");
        p = put_uint(p, n);
        p = put_text(p, " ");
        emit(put_uint(p, elapsed(t0, t1)));
    }
    for (r = 0u; r < BENCH_ROWS; ++r) {
        @PREFIX@_input in;
        @PREFIX@_output out;
        uint32_t* top;
        int status;
        load_row(&in, bench_inputs[r]);
        memset(&out, 0, sizeof out);
        top = paint();
        t0 = SYST_CVR;
        status = @PREFIX@_eval(&in, &out);
        t1 = SYST_CVR;
        n = used(top);
        deepest = n > deepest ? n : deepest;
        failures += status != @GUARD@_OK;
        p = head("R ", r, status, elapsed(t0, t1));
        p = put_reals(p, out.tau, 6);
        p = put_reals(p, out.e_v, 6);
        emit(put_reals(p, out.alpha, 6));
        {
            const casadi_real* arg[@PREFIX@_SZ_ARG];
            casadi_real* res[@PREFIX@_SZ_RES];
            casadi_int iw[@PREFIX@_SZ_IW + 1];
            casadi_real w[@PREFIX@_SZ_W + 1];
            @PREFIX@_output raw;
            arg[0] = in.eta;
            arg[1] = in.nu;
            arg[2] = in.consensus;
            arg[3] = in.consensus_rate;
            arg[4] = in.ref;
            arg[5] = in.att_ref;
            arg[6] = in.offset;
            arg[7] = in.gains;
            res[0] = raw.tau;
            res[1] = raw.e_v;
            res[2] = raw.alpha;
            t0 = SYST_CVR;
            status = @PREFIX@(arg, res, iw, w, 0);
            t1 = SYST_CVR;
            emit(head("F ", r, status, elapsed(t0, t1)));
        }
#ifdef @GUARD@_N_ACTUATORS
        {
            @PREFIX@_allocation_input a;
            @PREFIX@_allocation_output b;
            memcpy(a.nu, in.nu, sizeof a.nu);
            memcpy(a.tau_q, out.tau, sizeof a.tau_q);
            memset(&b, 0, sizeof b);
            top = paint();
            t0 = SYST_CVR;
            status = @PREFIX@_allocate(&a, &b);
            t1 = SYST_CVR;
            n = used(top);
            deepest_alloc = n > deepest_alloc ? n : deepest_alloc;
            /* not converged within the bound is a valid answer (within the limits) */
            failures += status != @GUARD@_OK && status != @GUARD@_E_NOT_CONVERGED;
            p = head("A ", r, status, elapsed(t0, t1));
            p = put_reals(p, b.u, @GUARD@_N_ACTUATORS);
            p = put_reals(p, b.tau_applied, 6);
            p = put_reals(p, b.saturated, @GUARD@_N_ACTUATORS);
            emit(put_reals(p, &b.residual, 1));
        }
#endif
    }
    p = put_text(line, "S ");
    emit(put_uint(p, deepest));
    p = put_text(line, "SA ");
    emit(put_uint(p, deepest_alloc));
    return failures != 0;
}
