/* @PREFIX@_testbench.c -- check the controller with no Python at all.
 *
 * Reads rows of 45 comma-separated inputs (eta[6], nu[6], consensus[3],
 * consensus_rate[3], ref[9], att_ref[9], offset[3], gains[6]) from a CSV file
 * (or stdin with "-"); lines starting with '#' are comments, blank lines are
 * skipped, and the first line may be a header (starting with a letter). A row must hold exactly 45 numbers and nothing else (spaces and
 * tabs around them allowed, at most LINE_MAX_CHARS characters): any other row
 * stops the run with exit status 2 and its line number. Writes one row per
 * input: status, tau[6], e_v[6], alpha[6], with @DIGITS@ significant digits (exact
 * round trip of the API's @REAL@); exit status 1 if any row's status is not OK.
 * The inputs are read as doubles and rounded to @REAL@.
@ALLOCATION_DOC@
 *
 * usage: @PREFIX@_testbench INPUT.csv [OUTPUT.csv]
 */
#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "@PREFIX@_api.h"

#define N_IN 45
#define LINE_MAX_CHARS 8192

static const char* skip_blanks(const char* p) {
    while (*p == ' ' || *p == '\t') {
        ++p;
    }
    return p;
}

/* 1 if `line` is exactly N_IN comma-separated numbers, else 0. */
static int parse_row(const char* line, double* v) {
    const char* p = line;
    char* end;
    int k;
    for (k = 0; k < N_IN; ++k) {
        p = skip_blanks(p);
        v[k] = strtod(p, &end);
        if (end == p) {
            return 0;
        }
        p = skip_blanks(end);
        if (k < N_IN - 1) {
            if (*p != ',') {
                return 0;
            }
            ++p;
        }
    }
    if (*p == '\r') {
        ++p;
    }
    return *p == '\n' || *p == '\0';
}

static void copy_in(@PREFIX@_real* dst, const double* src, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        dst[i] = (@PREFIX@_real)src[i]; /* rounded to nearest in single precision */
    }
}

static void fill(@PREFIX@_input* in, const double* v) {
    copy_in(in->eta, v, 6);
    copy_in(in->nu, v + 6, 6);
    copy_in(in->consensus, v + 12, 3);
    copy_in(in->consensus_rate, v + 15, 3);
    copy_in(in->ref, v + 18, 9);
    copy_in(in->att_ref, v + 27, 9);
    copy_in(in->offset, v + 36, 3);
    copy_in(in->gains, v + 39, 6);
}

static void write_vec(FILE* f, const @PREFIX@_real* x, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        fprintf(f, ",%.@DIGITS@g", (double)x[i]);
    }
}

int main(int argc, char** argv) {
    static char line[LINE_MAX_CHARS];
    double v[N_IN];
    FILE* in;
    FILE* out;
    long row = 0;
    int failures = 0;

    if (argc < 2 || argc > 3) {
        fprintf(stderr, "usage: %s INPUT.csv [OUTPUT.csv]\n", argv[0]);
        return 2;
    }
    in = strcmp(argv[1], "-") == 0 ? stdin : fopen(argv[1], "r");
    if (in == NULL) {
        fprintf(stderr, "%s: cannot open %s\n", argv[0], argv[1]);
        return 2;
    }
    out = argc == 3 ? fopen(argv[2], "w") : stdout;
    if (out == NULL) {
        fprintf(stderr, "%s: cannot open %s for writing\n", argv[0], argv[2]);
        return 2;
    }
    fprintf(out, "status,tau_0,tau_1,tau_2,tau_3,tau_4,tau_5,e_v_0,e_v_1,e_v_2,e_v_3,e_v_4,e_v_5,"
                 "alpha_0,alpha_1,alpha_2,alpha_3,alpha_4,alpha_5@ALLOCATION_COLUMNS@\n");
    while (fgets(line, sizeof line, in) != NULL) {
        @PREFIX@_input x;
        @PREFIX@_output y;
        int status;
        size_t len = strlen(line);
        ++row;
        /* a line fgets did not read to its newline is too long, or a NUL byte cut it */
        if (len == 0 || (line[len - 1] != '\n' && !feof(in))) {
            fprintf(stderr, "%s: line %ld: longer than %d characters or contains a NUL byte\n", argv[0],
                    row, LINE_MAX_CHARS - 2);
            return 2;
        }
        if (line[0] == '#' || (row == 1 && isalpha((unsigned char)line[0])) || line[0] == '\n'
            || (line[0] == '\r' && line[1] == '\n')) {
            continue;
        }
        if (!parse_row(line, v)) {
            fprintf(stderr, "%s: line %ld: expected exactly %d comma-separated numbers\n", argv[0], row,
                    N_IN);
            return 2;
        }
        fill(&x, v);
        memset(&y, 0, sizeof y);
        status = @PREFIX@_eval(&x, &y);
        failures += status != 0;
        fprintf(out, "%d", status);
        write_vec(out, y.tau, 6);
        write_vec(out, y.e_v, 6);
        write_vec(out, y.alpha, 6);
@ALLOCATION_BENCH@
        fputc('\n', out);
    }
    if (in != stdin) {
        fclose(in);
    }
    if (out != stdout) {
        fclose(out);
    }
    return failures ? 1 : 0;
}
