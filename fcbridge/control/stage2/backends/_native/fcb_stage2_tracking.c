/* Log-barrier interior-point solver for the tracking stage-2 problem (stage2/problems/tracking.py), compiled C.
 *
 *     minimise    ½xᵀQx + qᵀx + c                                    (Q ⪰ 0 dense, given per call)
 *     subject to  the region problem's rows, cones and two LMIs, and τ ≥ τ_floor (one more linear row)
 *
 * The method, the data layout and the constraint handling are fcb_stage2_region.c's, compiled here with
 * FCB_QUADRATIC: the objective's value, gradient t(Qx + q), Hessian tQ and the predictor direction −(Qx + q)
 * replace the region objective's, and the data end with Q (nv², row-major), q (nv) and c. The gap test
 * ν/t ≤ gap_tol·max(1, |f|) is relative to f including c (the wrapper scales the data so that f(0) = 1).
 *
 * Start: the caller's x (ΔK = 0, w strictly above |K − G|) with τ midway between τ_floor and the largest τ
 * that keeps the sector LMI at ΔK = 0. Where even τ just above τ_floor breaks it (K alone is slower than
 * the floor at this state), phase I runs the region method on the same data with the floor row relaxed,
 * maximising τ (ρ = 0, to a loose gap), and the quadratic stage starts from its answer, τ moved halfway down to
 * the floor (LMI 0 only gains slack), if that answer clears the floor; else the
 * call returns FCB_R_INFEASIBLE_START (the problem is infeasible or too close to it) and the caller hands it
 * to Clarabel. info[RI_NEWTON] counts the Newton steps of both phases.
 *
 * Plain C99, no Python API, no allocation (stack ≈ 200 kB), no I/O, reentrant.
 */

#define FCB_QUADRATIC 1
#define FCB_ABI 1

#include "fcb_stage2_region.c"

#define MAXDATA                                                                                                  \
    (MAXP * MAXV + MAXP + MAXS * MAXD * MAXV + MAXS * MAXD + 2 * MAXB * MAXB * (MAXV + 1) + MAXV * MAXV + MAXV + 1)
#define PHASE1_RELAXED 1e6 /* the floor row's bound in phase I: τ > −1e6 */
#define PHASE1_GAP 1e-3    /* phase I's gap tolerance */

FCB_INLINE int floor_row(const dims_t D, const double *A, int r, int tau_index)
{
    for (int k = 0; k < D.nv; ++k)
        if ((k == tau_index) != (A[r * D.nv + k] != 0.0)) return 0;
    return A[r * D.nv + tau_index] < 0.0;
}

FCB_INLINE int solve_two_phase(const dims_t D, const long size, const double *data, const double *opts, double *x,
                               double *info)
{
    double x0[MAXV], info1[RI_COUNT] = {0}, popt[RO_COUNT], buf[MAXDATA];
    for (int k = 0; k < D.nv; ++k) x0[k] = x[k];
    const int st = solve_impl(D, size, data, opts, x, info, 1);
    if (st != FCB_R_INFEASIBLE_START) return st;
    const double tau_d = opts[RO_TAU_INDEX];
    if (!(tau_d >= 0.0 && tau_d < D.nv)) return FCB_R_INVALID;
    const int tau_index = (int)tau_d;
    double floor = -INFINITY;
    for (long k = 0; k < size; ++k) buf[k] = data[k];
    for (int r = 0; r < D.p; ++r)
        if (floor_row(D, data, r, tau_index)) {
            const double v = data[(size_t)D.p * D.nv + r] / data[r * D.nv + tau_index];
            if (v > floor) floor = v;
            buf[(size_t)D.p * D.nv + r] = PHASE1_RELAXED;
        }
    if (!isfinite(floor)) return FCB_R_INFEASIBLE_START;
    for (int k = 0; k < RO_COUNT; ++k) popt[k] = opts[k];
    popt[RO_RHO] = 0.0;
    popt[RO_GAP_TOL] = PHASE1_GAP; /* a start, not an answer: stop well inside */
    popt[RO_LOOSE_TOL] = 10.0 * PHASE1_GAP;
    for (int k = 0; k < D.nv; ++k) x[k] = x0[k];
    const int st1 = solve_impl(D, size, buf, popt, x, info1, 0);
    if ((st1 != FCB_R_SOLVED && st1 != FCB_R_ALMOST) || !(x[tau_index] > floor)) {
        info[RI_NEWTON] = info1[RI_NEWTON];
        return FCB_R_INFEASIBLE_START;
    }
    x[tau_index] = floor + 0.5 * (x[tau_index] - floor); /* away from LMI 0's boundary: −τP only adds slack */
    const int st2 = solve_impl(D, size, data, opts, x, info, 1);
    info[RI_NEWTON] += info1[RI_NEWTON];
    return st2;
}

int fcb_tracking_solve(const int *dims, const double *data, const double *opts, double *x, double *info)
{
    if (!dims || !data || !opts || !x || !info) return FCB_R_INVALID;
    for (int k = 0; k < RI_COUNT; ++k) info[k] = 0.0;
    const long size = fcb_tracking_data_size(dims);
    if (size < 0 || size > MAXDATA) return FCB_R_INVALID;
    const dims_t D = {dims[D_NV], dims[D_NK], dims[D_P], dims[D_NS], dims[D_D], dims[D_NB0], dims[D_NB1]};
    /* the fixed-wing stage 2 (m = 2, N = 4, the region rows and the floor): constant sizes unroll the loops */
    if (D.nv == 13 && D.nk == 8 && D.p == 30 && D.ns == 2 && D.d == 5 && D.nb0 == 4 && D.nb1 == 6) {
        const dims_t C = {13, 8, 30, 2, 5, 4, 6};
        return solve_two_phase(C, size, data, opts, x, info);
    }
    return solve_two_phase(D, size, data, opts, x, info);
}
