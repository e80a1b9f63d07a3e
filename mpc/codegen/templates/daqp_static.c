/* sma-casadi: daqp's setup_daqp(), without heap allocation (see mpc/codegen/patch.py and docs/codegen.md).
 *
 * CasADi's QP call runs setup_daqp() in every step, which mallocs daqp's workspace
 * (16 arrays), and frees it all before returning. This function does the same steps,
 * in the same order, with the arrays below instead: allocate_daqp_workspace (iterates,
 * LDL' factors, working set) and reset_daqp_workspace, setup_daqp_ldp (scaling,
 * M, d, constraint states, R^-1, v) and update_ldp, setup_daqp_bnb (nothing: no
 * binary constraints) and activate_constraints. Every step still starts from a
 * freshly set-up workspace, so the arithmetic is the one CasADi's Python plugin runs.
 * The arrays are sized for this QP only: n = ${n} variables, m = ${m} constraints of
 * which ms = ${n} simple bounds, no soft or binary constraints (anything else returns
 * ${PREFIX}_DAQP_UNSUPPORTED, a failed QP, before touching the arrays). Written for
 * the daqp shipped with casadi ${casadi_version}. Not reentrant (static arrays). */
#include <daqp/utils.h>

#define ${PREFIX}_DAQP_N ${n}
#define ${PREFIX}_DAQP_M ${m}
#define ${PREFIX}_DAQP_UNSUPPORTED (-100)

static c_float ${prefix}_daqp_lam[${PREFIX}_DAQP_N + 1];
static c_float ${prefix}_daqp_lam_star[${PREFIX}_DAQP_N + 1];
static int ${prefix}_daqp_ws[${PREFIX}_DAQP_N + 1];
static c_float ${prefix}_daqp_d[${PREFIX}_DAQP_N + 1];
static c_float ${prefix}_daqp_xldl[${PREFIX}_DAQP_N + 1];
static c_float ${prefix}_daqp_zldl[${PREFIX}_DAQP_N + 1];
static c_float ${prefix}_daqp_l[(${PREFIX}_DAQP_N + 1) * (${PREFIX}_DAQP_N + 2) / 2];
static c_float ${prefix}_daqp_u[${PREFIX}_DAQP_N];
static c_float ${prefix}_daqp_xold[${PREFIX}_DAQP_N];
static c_float ${prefix}_daqp_scaling[${PREFIX}_DAQP_M];
static c_float ${prefix}_daqp_m[(${PREFIX}_DAQP_M - ${PREFIX}_DAQP_N) * ${PREFIX}_DAQP_N + 1];
static c_float ${prefix}_daqp_dupper[${PREFIX}_DAQP_M];
static c_float ${prefix}_daqp_dlower[${PREFIX}_DAQP_M];
static int ${prefix}_daqp_sense[${PREFIX}_DAQP_M];
static c_float ${prefix}_daqp_rinv[${PREFIX}_DAQP_N * (${PREFIX}_DAQP_N + 1) / 2];
static c_float ${prefix}_daqp_v[${PREFIX}_DAQP_N];

static int ${prefix}_daqp_setup_static(DAQPProblem *qp, DAQPWorkspace *work,
                                       c_float *setup_time) {
    int i, flag, mask;
    if (setup_time) *setup_time = 0; /* not measured */
    if (qp->n != ${PREFIX}_DAQP_N || qp->m != ${PREFIX}_DAQP_M || qp->ms != ${PREFIX}_DAQP_N
        || !work->settings) return ${PREFIX}_DAQP_UNSUPPORTED;
    for (i = 0; i < qp->m; ++i)
        if (qp->sense[i] & (SOFT | BINARY)) return ${PREFIX}_DAQP_UNSUPPORTED;
    /* allocate_daqp_workspace(work, n, 0) */
    work->n = qp->n;
    work->Rinv = NULL;
    work->v = NULL;
    work->scaling = NULL;
    work->lam = ${prefix}_daqp_lam;
    work->lam_star = ${prefix}_daqp_lam_star;
    work->WS = ${prefix}_daqp_ws;
    work->D = ${prefix}_daqp_d;
    work->xldl = ${prefix}_daqp_xldl;
    work->zldl = ${prefix}_daqp_zldl;
    work->L = ${prefix}_daqp_l;
    work->u = ${prefix}_daqp_u;
    work->x = work->u;
    work->xold = ${prefix}_daqp_xold;
    work->bnb = NULL;
    reset_daqp_workspace(work);
    /* setup_daqp_ldp(work, qp) */
    work->n = qp->n;
    work->m = qp->m;
    work->ms = qp->ms;
    work->qp = qp;
    work->scaling = ${prefix}_daqp_scaling;
    for (i = 0; i < qp->ms; ++i) work->scaling[i] = 1.0;
    work->M = ${prefix}_daqp_m;
    work->dupper = ${prefix}_daqp_dupper;
    work->dlower = ${prefix}_daqp_dlower;
    work->sense = ${prefix}_daqp_sense;
    work->RinvD = NULL;
    mask = UPDATE_M + UPDATE_d + UPDATE_sense;
    if (qp->H != NULL) {
        work->Rinv = ${prefix}_daqp_rinv;
        mask += UPDATE_Rinv;
    }
    if (qp->f != NULL || work->settings->eps_prox != 0) {
        work->v = ${prefix}_daqp_v;
        mask += UPDATE_v;
    }
    flag = update_ldp(mask, work);
    if (flag < 0) {
        work->sense = NULL;
        work->settings = NULL;
        return flag;
    }
    /* setup_daqp_bnb(work, 0, 0) does nothing; then the initial active set */
    flag = activate_constraints(work);
    if (flag < 0) {
        work->settings = NULL;
        return flag;
    }
    return 1;
}

