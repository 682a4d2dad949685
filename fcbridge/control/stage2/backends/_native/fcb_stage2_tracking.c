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
 * fcb_tracking_horizon builds the horizon objective (stage2/problems/tracking.py, horizon_objective) in the
 * layout the solver reads: Q (nv², row-major), q (nv), then c and the scale, with f(0) = 1.
 *
 * Plain C99, no Python API, no allocation (stack ≈ 200 kB), no I/O, reentrant.
 */

#define FCB_QUADRATIC 1
#define FCB_ABI 4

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
    return solve_two_phase(D, size, data, opts, x, info);
}

/* ---- the horizon objective (horizon_sensitivities and horizon_objective of stage2/problems/tracking.py) ---- */

#define HN 8                 /* state size N */
#define HM 4                 /* inputs m */
#define HK (HN * HM)         /* ΔK entries mN */
#define HTERMS 16            /* the Van Loan series' terms (‖J dt‖₁ ≤ 1/2) */
#define HSCALE_FLOOR 1e-9    /* f(0) below this is scaled as this */
#define HMAX_SUBSTEPS 100000 /* ‖J‖₁ beyond this per sample is not a flight state */

enum { HS_N, HS_M, HS_STEPS, HS_NV, HS_COUNT };
enum { HP_DT, HP_RHO_E, HP_RHO_0, HP_WEIGHTS }; /* then m input weights w_i */

/* One step dt of the Van Loan exponential: Φ = e^{J dt} (N²) and Ψ[(r·nk + a)·N + s] for a = iN + j,
 * Ψ_a = Σ_{p+q < TERMS} dt^{p+q+1}/(p+q+1)! (J^p L2)_{:,i} (J^q)_{j,:}. */
FCB_INLINE void van_loan_step(const int N, const int m, const double *J, const double *L2, double dt, double *Phi,
                               double *Psi)
{
    double pw[HTERMS][HN * HN], U[HTERMS][HN * HM], D[HTERMS][HN * HN], c[2 * HTERMS + 1];
    const int nk = m * N;
    c[0] = 1.0; /* c[k] = dt^k / k! */
    for (int k = 1; k <= 2 * HTERMS; ++k) c[k] = c[k - 1] * dt / k;
    for (int a = 0; a < N * N; ++a) pw[0][a] = (a / N == a % N) ? 1.0 : 0.0;
    for (int k = 1; k < HTERMS; ++k)
        for (int r = 0; r < N; ++r)
            for (int s = 0; s < N; ++s) {
                double v = 0.0;
                for (int t = 0; t < N; ++t) v += pw[k - 1][r * N + t] * J[t * N + s];
                pw[k][r * N + s] = v;
            }
    for (int a = 0; a < N * N; ++a) {
        double v = 0.0;
        for (int k = 0; k < HTERMS; ++k) v += c[k] * pw[k][a];
        Phi[a] = v;
    }
    for (int p = 0; p < HTERMS; ++p) {
        for (int r = 0; r < N; ++r)
            for (int i = 0; i < m; ++i) {
                double v = 0.0;
                for (int t = 0; t < N; ++t) v += pw[p][r * N + t] * L2[t * m + i];
                U[p][r * m + i] = v;
            }
        for (int a = 0; a < N * N; ++a) {
            double v = 0.0;
            for (int q = 0; p + q < HTERMS; ++q) v += c[p + q + 1] * pw[q][a];
            D[p][a] = v;
        }
    }
    for (int r = 0; r < N; ++r)
        for (int i = 0; i < m; ++i)
            for (int j = 0; j < N; ++j)
                for (int s = 0; s < N; ++s) {
                    double v = 0.0;
                    for (int p = 0; p < HTERMS; ++p) v += U[p][r * m + i] * D[p][j * N + s];
                    Psi[(r * nk + i * N + j) * N + s] = v;
                }
}

/* Σ_k Δ (Φ_k + Γ_k x)ᵀ W (Φ_k + Γ_k x) + (ρ_e‖ẽ‖² + ρ_0) Σ_i w_i‖x_i‖² (x_i: row i of ΔK) over the horizon's
 * samples as ½xᵀQx + qᵀx + c, scaled so that f(0) = 1. sizes: N, m, steps, nv; data: J (N²), L2 (N·m), ẽ (N),
 * W (N²), row-major; params: Δ, ρ_e, ρ_0, w (m); out: Q (nv²), q (nv), c, scale. Returns 0, or FCB_R_INVALID
 * (sizes, data). */
/* The builder for sizes already checked (N, m passed as constants by the caller where it can, so the loops unroll). */
FCB_INLINE int horizon_impl(const int N, const int m, const int steps, const int nv, const double *data,
                            const double *params, double *out)
{
    const int nk = m * N;
    const double *J = data, *L2 = J + N * N, *xi = L2 + N * m, *W = xi + N;
    const double dt = params[HP_DT];
    double norm1 = 0.0; /* ‖J‖₁: the largest column sum of |J| */
    for (int s = 0; s < N; ++s) {
        double v = 0.0;
        for (int r = 0; r < N; ++r) v += fabs(J[r * N + s]);
        norm1 = v > norm1 ? v : norm1;
    }
    const double rr = ceil(2.0 * dt * norm1);
    if (!(dt > 0.0) || !(rr <= HMAX_SUBSTEPS)) return FCB_R_INVALID;
    const int sub = rr < 1.0 ? 1 : (int)rr;
    double Phi[HN * HN], Psi[HN * HK * HN], y[HN], y1[HN], G[HN * HK], G1[HN * HK], WG[HN * HK];
    double Qk[HK * HK] = {0}, qk[HK] = {0}, c = 0.0, xx = 0.0;
    van_loan_step(N, m, J, L2, dt / sub, Phi, Psi);
    for (int r = 0; r < N; ++r) y[r] = xi[r], xx += xi[r] * xi[r];
    for (int a = 0; a < N * nk; ++a) G[a] = 0.0;
    for (int k = 0; k < steps; ++k) {
        for (int u = 0; u < sub; ++u) { /* y ← Φy, G ← ΦG + Ψy (Ψ with the old y) */
            for (int r = 0; r < N; ++r) {
                double v = 0.0;
                for (int t = 0; t < N; ++t) v += Phi[r * N + t] * y[t];
                y1[r] = v;
                for (int a = 0; a < nk; ++a) {
                    double g = 0.0;
                    for (int t = 0; t < N; ++t) g += Phi[r * N + t] * G[t * nk + a] + Psi[(r * nk + a) * N + t] * y[t];
                    G1[r * nk + a] = g;
                }
            }
            for (int r = 0; r < N; ++r) y[r] = y1[r];
            for (int a = 0; a < N * nk; ++a) G[a] = G1[a];
        }
        for (int r = 0; r < N; ++r) {
            double wy = 0.0;
            for (int t = 0; t < N; ++t) wy += W[r * N + t] * y[t];
            c += dt * y[r] * wy;
            for (int a = 0; a < nk; ++a) {
                double v = 0.0;
                for (int t = 0; t < N; ++t) v += W[r * N + t] * G[t * nk + a];
                WG[r * nk + a] = v;
            }
        }
        for (int a = 0; a < nk; ++a) {
            double v = 0.0;
            for (int r = 0; r < N; ++r) v += WG[r * nk + a] * y[r];
            qk[a] += 2.0 * dt * v;
            for (int b = 0; b < nk; ++b) {
                double h = 0.0;
                for (int r = 0; r < N; ++r) h += G[r * nk + a] * WG[r * nk + b];
                Qk[a * nk + b] += 2.0 * dt * h;
            }
        }
    }
    const double reg = 2.0 * (params[HP_RHO_E] * xx + params[HP_RHO_0]);
    const double scale = 1.0 / (c > HSCALE_FLOOR ? c : HSCALE_FLOOR);
    double *Q = out, *q = out + nv * nv;
    for (int a = 0; a < nv * nv + nv; ++a) out[a] = 0.0;
    for (int a = 0; a < nk; ++a) {
        for (int b = 0; b < nk; ++b) Q[a * nv + b] = scale * 0.5 * (Qk[a * nk + b] + Qk[b * nk + a]);
        Q[a * nv + a] += scale * reg;
        /* a row weighted w ≠ 1 adds (w − 1) of the same term (w = 1: the bits of the unweighted sum) */
        const double w = params[HP_WEIGHTS + a / N];
        if (w != 1.0) Q[a * nv + a] += reg * scale * (w - 1.0);
        q[a] = scale * qk[a];
    }
    out[nv * nv + nv] = scale * c;
    out[nv * nv + nv + 1] = scale;
    for (int a = 0; a < nv * nv + nv + 2; ++a)
        if (!isfinite(out[a])) return FCB_R_INVALID;
    return 0;
}

int fcb_tracking_horizon(const int *sizes, const double *data, const double *params, double *out)
{
    if (!sizes || !data || !params || !out) return FCB_R_INVALID;
    const int N = sizes[HS_N], m = sizes[HS_M], steps = sizes[HS_STEPS], nv = sizes[HS_NV];
    if (N < 1 || N > HN || m < 1 || m > HM || steps < 1 || nv < m * N || nv > MAXV) return FCB_R_INVALID;
    if (N == 4 && m == 2) return horizon_impl(4, 2, steps, nv, data, params, out); /* the fixed-wing sizes */
    return horizon_impl(N, m, steps, nv, data, params, out);
}
