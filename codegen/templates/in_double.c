/* in_double.c -- one function of the single-precision C behind CasADi's external ABI in double
 * (filled once per function by codegen.generate.in_double_text). */
static const int @NAME@_nnz_in[@NIN@] = {@NNZ_IN@};
static const int @NAME@_nnz_out[@NOUT@] = {@NNZ_OUT@};

casadi_int @NAME@_in_double_n_in(void) { return @NAME@_n_in(); }
casadi_int @NAME@_in_double_n_out(void) { return @NAME@_n_out(); }
const char* @NAME@_in_double_name_in(casadi_int i) { return @NAME@_name_in(i); }
const char* @NAME@_in_double_name_out(casadi_int i) { return @NAME@_name_out(i); }
const casadi_int* @NAME@_in_double_sparsity_in(casadi_int i) { return @NAME@_sparsity_in(i); }
const casadi_int* @NAME@_in_double_sparsity_out(casadi_int i) { return @NAME@_sparsity_out(i); }

int @NAME@_in_double_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {
    if (sz_arg) *sz_arg = @NIN@;
    if (sz_res) *sz_res = @NOUT@;
    if (sz_iw) *sz_iw = 0;
    if (sz_w) *sz_w = 0;
    return 0;
}

int @NAME@_in_double(const double** arg, double** res, casadi_int* iw, double* w, int mem) {
    float in[@TOTAL_IN@ + 1], out[@TOTAL_OUT@ + 1] = {0.0f}, fw[@NAME@_SZ_W + 1];
    const float* farg[@NAME@_SZ_ARG];
    float* fres[@NAME@_SZ_RES];
    casadi_int fiw[@NAME@_SZ_IW + 1];
    int i, k, at = 0, status;
    (void)iw;
    (void)w;
    (void)mem;
    for (k = 0; k < @NIN@; ++k) {
        for (i = 0; i < @NAME@_nnz_in[k]; ++i) {
            in[at + i] = arg[k] ? (float)arg[k][i] : 0.0f;
        }
        farg[k] = in + at;
        at += @NAME@_nnz_in[k];
    }
    for (k = @NIN@; k < @NAME@_SZ_ARG; ++k) {
        farg[k] = 0;
    }
    at = 0;
    for (k = 0; k < @NOUT@; ++k) {
        fres[k] = out + at;
        at += @NAME@_nnz_out[k];
    }
    for (k = @NOUT@; k < @NAME@_SZ_RES; ++k) {
        fres[k] = 0;
    }
    status = @NAME@(farg, fres, fiw, fw, 0);
    at = 0;
    for (k = 0; k < @NOUT@; ++k) {
        for (i = 0; i < @NAME@_nnz_out[k]; ++i) {
            if (res[k]) res[k][i] = (double)out[at + i];
        }
        at += @NAME@_nnz_out[k];
    }
    return status;
}
