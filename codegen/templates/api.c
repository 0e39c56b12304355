/* @PREFIX@_api.c -- implementation of @PREFIX@_api.h (see there). */
#include <math.h>
#include <stddef.h>

#include "@PREFIX@.h"
#include "@PREFIX@_api.h"

#define PITCH_LIMIT @PITCH_LIMIT@
#define DELTA_MAX @DELTA_MAX@

const @PREFIX@_real @PREFIX@_scenario_gains[@N_GAINS@] = {@SCENARIO_GAINS@};

static int all_finite(const @PREFIX@_real* x, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(x[i])) {
            return 0;
        }
    }
    return 1;
}

static int inputs_finite(const @PREFIX@_input* in) {
    return all_finite(in->eta, 6) && all_finite(in->nu, 6) && all_finite(in->consensus, 3)
        && all_finite(in->consensus_rate, 3) && all_finite(in->ref, 9)
        && all_finite(in->att_ref, 9) && all_finite(in->offset, 3) && all_finite(in->gains, 6);
}

int @PREFIX@_eval(const @PREFIX@_input* in, @PREFIX@_output* out) {
    const casadi_real* arg[@PREFIX@_SZ_ARG];
    casadi_real* res[@PREFIX@_SZ_RES];
    casadi_int iw[@PREFIX@_SZ_IW + 1];
    casadi_real w[@PREFIX@_SZ_W + 1];
    const @PREFIX@_real* g;

    if (in == NULL || out == NULL) {
        return @GUARD@_E_NULL;
    }
    if (!inputs_finite(in)) {
        return @GUARD@_E_NONFINITE_INPUT;
    }
    if (fabs(in->eta[4]) >= PITCH_LIMIT || fabs(in->att_ref[1]) >= PITCH_LIMIT) {
        return @GUARD@_E_PITCH;
    }
    g = in->gains;
    if (!(g[@GUARD@_GAIN_K_E1] > 0.0 && g[@GUARD@_GAIN_K_E2] > 0.0 && g[@GUARD@_GAIN_K_EV] > 0.0
          && g[@GUARD@_GAIN_EPSILON] > 0.0 && g[@GUARD@_GAIN_DELTA] >= 0.0 && g[@GUARD@_GAIN_DELTA] < DELTA_MAX
          && g[@GUARD@_GAIN_TAU_MIN] >= 0.0)) {
        return @GUARD@_E_GAINS;
    }
    arg[0] = in->eta;
    arg[1] = in->nu;
    arg[2] = in->consensus;
    arg[3] = in->consensus_rate;
    arg[4] = in->ref;
    arg[5] = in->att_ref;
    arg[6] = in->offset;
    arg[7] = in->gains;
    res[0] = out->tau; /* written in place: no copy of the outputs on the stack */
    res[1] = out->e_v;
    res[2] = out->alpha;
    if (@PREFIX@(arg, res, iw, w, 0) != 0) {
        return @GUARD@_E_EVAL;
    }
    if (!(all_finite(out->tau, 6) && all_finite(out->e_v, 6) && all_finite(out->alpha, 6))) {
        return @GUARD@_E_NONFINITE_OUTPUT;
    }
    return @GUARD@_OK;
}
@ALLOCATION_C@
