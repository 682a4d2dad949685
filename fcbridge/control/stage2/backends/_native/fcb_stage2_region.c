/* Log-barrier interior-point solver for the region stage-2 problem (stage2/problems/region.py), compiled C.
 *
 *     minimise    f0(x) = −x_τ + ρ Σ_{a<nk} x_a²                       (maximise τ − ρ‖ΔK‖²_F)
 *     subject to  b − A x ≥ 0                                           (p linear rows)
 *                 z_i = z0_i + Z_i x,  z_i0 ≥ ‖z_i,1:‖                  (ns second-order cones of size d)
 *                 S_l(x) = F0_l + Σ_k x_k F_lk ⪰ 0,  l = 0, 1             (two LMIs of size nb_l)
 *
 * For stage 2: x = (vec_r ΔK, τ, vec_r w), LMI 0 the Schur form of the sector LMI
 * −(Hs + PL2ΔK + ΔKᵀ(PL2)ᵀ + τP) ⪰ 0, LMI 1 [[k I, K + ΔK], [·, k I]] ⪰ 0, the cones the inclusion
 * rows, the linear rows the box, τ ≤ τ_max and the |·| of the d̄ tightening. The C code knows none
 * of this: it sees dense data, and τ only as the variable that restores LMI 0 when decreased.
 *
 * Method (Boyd & Vandenberghe §11.3): minimise φ_t = t f0 + B, B = −Σ log s_k − Σ log(z_i0² − ‖z_i,1:‖²)
 * − Σ log det S_l (a self-concordant barrier of degree ν = p + 2 ns + nb_0 + nb_1) by Newton's method
 * for t = t0, μ t0, μ² t0, … until ν/t ≤ gap_tol · max(1, |f0|), which bounds f0(x) − f0*. With W_l = S_l⁻¹:
 *
 *     ∇B   = Σ_k a_k/s_k − Σ_i 2 Z_iᵀ Jz_i / g_i − Σ_l [tr(W_l F_lk)]_k,     J = diag(1, −1, …, −1)
 *     ∇²B  = Σ_k a_k a_kᵀ/s_k² + Σ_i (4 v_i v_iᵀ/g_i² − 2 Z_iᵀ J Z_i/g_i) + Σ_l [tr(W_l F_lk W_l F_lj)]_kj
 *
 * with g_i = z_iᵀ J z_i and v_i = Z_iᵀ J z_i. Steps are halved until the point is strictly feasible
 * (linear slacks > 0, z_i0 > 0 and g_i > 0, Cholesky of each S_l), then backtracked (Armijo) unless the
 * Newton decrement is below 0.2, where theory says the full step is feasible and decreasing (this
 * avoids comparing φ values of size t·f0 whose rounding dwarfs the decrease at large t). Every
 * iterate, and so the answer, is strictly feasible: the numpy verifier sees positive margins.
 *
 * After each centring a predictor step along the tangent of the central path (the Newton matrix
 * already factored, one solve) starts the next stage near its centre.
 *
 * Start: the caller's x (ΔK = 0, w strictly above |K − G|); τ is first capped below its upper row
 * and then decreased (by 1, 2, 4, … below the caller's guess) until LMI 0 is strictly feasible. If
 * any other constraint fails at the start the call returns FCB_R_INFEASIBLE_START and the caller
 * hands the problem to Clarabel.
 *
 * Cost: coefficient matrices of the form u e_jᵀ + e_j uᵀ (the sector LMI's ΔK_ij, the norm LMI's) are
 * detected once per call and their Hessian terms use the rank-2 formulas in lmi_grad_hess; a
 * coefficient with few nonzeros is also stored sparsely for building S_l(x). An LMI of the norm-bound form
 * [[a I, M(x)], [·, b I]] (the norm LMI) is detected too, and its barrier is that of the Schur complement
 * ab I − M Mᵀ (fcb_norm_lmi.h): the same function up to a constant, from a 2×2 Cholesky instead of a 6×6 one.
 *
 * Plain C99, no Python API, no allocation (fixed-size stack arrays, ≈ 100 kB), no I/O, reentrant.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "fcb_linalg.h"

#define FCB_REGION_ABI 2

/* FCB_QUADRATIC (defined by fcb_stage2_tracking.c before including this file) builds the same method for
 * the objective ½xᵀQx + qᵀx + c (data appended after the LMIs) under the fcb_tracking_ names; without
 * it the preprocessed code is the region solver's alone. */
#ifdef FCB_QUADRATIC
#define FCB_FN(name) fcb_tracking_##name
#define FCB_QUAD_ARG , const int quad
#else
#define FCB_FN(name) fcb_region_##name
#define FCB_ABI FCB_REGION_ABI
#define FCB_QUAD_ARG
#endif

#define MAXV 32  /* variables */
#define MAXP 96  /* linear rows */
#define MAXS 4   /* cones */
#define MAXD 12  /* cone size */
#define MAXB 8   /* LMI size */
#define MAXNZ 4  /* nonzeros per linear row */
#define MAXSP 16 /* nonzeros of an LMI coefficient matrix stored sparsely (more: treated as dense) */

#include "fcb_norm_lmi.h"

/* Return codes (shared meaning with fcb_stage2.c where they overlap). */
#define FCB_R_SOLVED 0
#define FCB_R_MAX_ITER 1
#define FCB_R_NUMERICAL 2
#define FCB_R_INVALID 3
#define FCB_R_ALMOST 4 /* the run stopped early; the last centred point meets loose_tol */
#define FCB_R_INFEASIBLE_START 5

enum { RO_RHO, RO_T0, RO_MU, RO_GAP_TOL, RO_NEWTON_TOL, RO_MAX_NEWTON, RO_TAU_INDEX, RO_LOOSE_TOL, RO_STAGE_TOL, RO_COUNT };
enum { RI_NEWTON, RI_OUTER, RI_GAP, RI_T, RI_DECREMENT, RI_COUNT };
enum { D_NV, D_NK, D_P, D_NS, D_D, D_NB0, D_NB1, D_COUNT };

int FCB_FN(abi_version)(void) { return FCB_ABI; }
int FCB_FN(n_options)(void) { return RO_COUNT; }
int FCB_FN(n_info)(void) { return RI_COUNT; }
int FCB_FN(n_dims)(void) { return D_COUNT; }

/* Doubles in the data vector for the given dims (−1 if out of range). Layout, all row-major:
 * A (p·nv), b (p), Z (ns·d·nv), z0 (ns·d), F0_0 (nb0²), F_0 (nv·nb0²), F0_1 (nb1²), F_1 (nv·nb1²). */
long FCB_FN(data_size)(const int *dims)
{
    const int nv = dims[D_NV], nk = dims[D_NK], p = dims[D_P], ns = dims[D_NS], d = dims[D_D];
    const int b0 = dims[D_NB0], b1 = dims[D_NB1];
    if (nv < 1 || nv > MAXV || nk < 0 || nk >= nv || p < 0 || p > MAXP || ns < 0 || ns > MAXS || d < 2 ||
        d > MAXD || b0 < 1 || b0 > MAXB || b1 < 1 || b1 > MAXB)
        return -1;
    return (long)p * nv + p + (long)ns * d * nv + (long)ns * d + (long)b0 * b0 * (nv + 1) + (long)b1 * b1 * (nv + 1)
#ifdef FCB_QUADRATIC
           + (long)nv * nv + nv + 1 /* Q (nv²), q (nv), c */
#endif
        ;
}

/* The sizes, passed by value. */
typedef struct {
    int nv, nk, p, ns, d, nb0, nb1;
} dims_t;
#define NB(D, l) ((l) ? (D).nb1 : (D).nb0)

typedef struct {
    double rho;
    const double *b, *Z, *z0, *F0[2], *F[2];
    /* sparse linear rows */
    int nnz[MAXP], idx[MAXP][MAXNZ];
    double val[MAXP][MAXNZ];
    /* which F_lk are nonzero, and Σ_i Z_iᵀ J Z_i (constant) */
    int fnz[2][MAXV];
    /* sparse copies of the F_lk, used for an LMI whose every F_lk has ≤ MAXSP nonzeros */
    /* F_lk = u e_jᵀ + e_j uᵀ (nonzeros only in row and column j): rank-2 shortcuts in the Hessian */
    int r2[2][MAXV], r2j[2][MAXV];
    double r2u[2][MAXV][MAXB];
    int sparse[2], sparse_value[2], spn[2][MAXV], spr[2][MAXV][MAXSP], spc[2][MAXV][MAXSP];
    double spv[2][MAXV][MAXSP];
    /* an LMI of the norm-bound form [[a I, M(x)], [·, b I]]: its barrier through the Schur complement */
    int norm[2];
    fcb_norm_lmi nl[2];
    double ZJZ[MAXS][MAXV * MAXV];
    int zn[MAXS], zc[MAXS][MAXV]; /* the columns of Z_i that are not zero */
#ifdef FCB_QUADRATIC
    int quad; /* 1: the objective ½xᵀQx + qᵀx + c; 0: the region's (phase I) */
    const double *Qo, *qo;
    double co;
#endif
} prob_t;

/* S = F0 + Σ_k x_k F_k for LMI l. */
FCB_INLINE void lmi_value(const dims_t D, const prob_t *q, int l, const int nb, const double *x, double *S)
{
    const int nn = nb * nb;
    for (int e = 0; e < nn; ++e) S[e] = q->F0[l][e];
    if (q->sparse_value[l]) {
        for (int k = 0; k < D.nv; ++k)
            for (int e = 0; e < q->spn[l][k]; ++e) S[q->spr[l][k][e] * nb + q->spc[l][k][e]] += x[k] * q->spv[l][k][e];
        return;
    }
    for (int k = 0; k < D.nv; ++k) {
        if (!q->fnz[l][k] || x[k] == 0.0) continue;
        const double *Fk = q->F[l] + (size_t)k * nn;
        for (int e = 0; e < nn; ++e) S[e] += x[k] * Fk[e];
    }
}

/* z_i = z0_i + Z_i x; returns g_i = z0² − ‖z_1:‖², or −1 if z0 ≤ 0. */
FCB_INLINE double soc_value(const dims_t D, const prob_t *q, int i, const double *x, double *z)
{
    const int d = D.d, nv = D.nv;
    const double *Zi = q->Z + (size_t)i * d * nv;
    for (int r = 0; r < d; ++r) {
        double s = q->z0[i * d + r];
        for (int e = 0; e < q->zn[i]; ++e) s += Zi[r * nv + q->zc[i][e]] * x[q->zc[i][e]];
        z[r] = s;
    }
    if (!(z[0] > 0.0)) return -1.0;
    double g = z[0] * z[0];
    for (int r = 1; r < d; ++r) g -= z[r] * z[r];
    return g;
}

FCB_INLINE double objective(const dims_t D, const prob_t *q, const double *x, int tau_index)
{
#ifdef FCB_QUADRATIC
    if (q->quad) return fcb_quad_value(D.nv, q->Qo, q->qo, q->co, x);
#endif
    double f = -x[tau_index];
    for (int a = 0; a < D.nk; ++a) f += q->rho * x[a] * x[a];
    return f;
}

/* Running Σ log v_k as one log of a product kept in [0.5, 1) by frexp (a log per factor costs more
 * than the rest of a barrier evaluation). frexp of a normal positive double is read off its bits
 * (exponent field E: the mantissa with field 1022 and exponent E − 1022, exactly frexp's answer, without
 * the library call); zero, subnormals, negatives, inf and NaN go to frexp itself. */
typedef struct { double m; long e; } logacc_t;
FCB_INLINE void logacc_mul(logacc_t *a, double v)
{
    const double p = a->m * v;
    uint64_t bits;
    memcpy(&bits, &p, sizeof bits);
    const uint64_t ef = (bits >> 52) & 0x7ffu;
    if (ef != 0u && ef != 0x7ffu && !(bits >> 63)) {
        bits = (bits & ~((uint64_t)0x7ff << 52)) | ((uint64_t)1022 << 52);
        memcpy(&a->m, &bits, sizeof bits);
        a->e += (long)ef - 1022;
        return;
    }
    int k;
    a->m = frexp(p, &k);
    a->e += k;
}
FCB_INLINE double logacc_value(const logacc_t *a) { return log(a->m) + (double)a->e * 0.69314718055994530942; }

/* Cholesky of S_l(x) (nb constant at the call), its det multiplied into acc; −1 outside the cone. */
FCB_INLINE int lmi_logdet(const dims_t D, const prob_t *q, const int l, const int nb, const double *x, logacc_t *acc)
{
    double S[MAXB * MAXB], L[MAXB * MAXB];
    if (q->norm[l]) { /* det Y of the Schur complement: det S_l up to the constant b^(n−m) */
        const int m = q->nl[l].m;
        if (fcb_norm_lmi_factor(&q->nl[l], x, S, L) != 0) return -1;
        for (int j = 0; j < m; ++j) logacc_mul(acc, L[j * m + j] * L[j * m + j]);
        return 0;
    }
    lmi_value(D, q, l, nb, x, S);
    if (fcb_chol(nb, S, L) != 0) return -1;
    for (int j = 0; j < nb; ++j) logacc_mul(acc, L[j * nb + j] * L[j * nb + j]);
    return 0;
}

/* φ_t(x) = t f0 + B(x), or +inf outside the interior; with want_value = 0 only the interior test
 * (returns 0 or +inf). */
FCB_INLINE double barrier_eval(const dims_t D, const prob_t *q, const double *x, double t, int tau_index, int want_value)
{
    logacc_t acc = {1.0, 0};
    for (int r = 0; r < D.p; ++r) {
        double s = q->b[r];
        for (int e = 0; e < q->nnz[r]; ++e) s -= q->val[r][e] * x[q->idx[r][e]];
        if (!(s > 0.0) || !isfinite(s)) return INFINITY;
        logacc_mul(&acc, s);
    }
    double z[MAXD];
    for (int i = 0; i < D.ns; ++i) {
        const double g = soc_value(D, q, i, x, z);
        if (!(g > 0.0) || !isfinite(g)) return INFINITY;
        logacc_mul(&acc, g);
    }
    if (lmi_logdet(D, q, 0, D.nb0, x, &acc) != 0 || lmi_logdet(D, q, 1, D.nb1, x, &acc) != 0) return INFINITY;
    if (!want_value) return 0.0;
    const double v = t * objective(D, q, x, tau_index) - logacc_value(&acc);
    return isfinite(v) ? v : INFINITY;
}

FCB_INLINE double barrier(const dims_t D, const prob_t *q, const double *x, double t, int tau_index)
{
    return barrier_eval(D, q, x, t, tau_index, 1);
}

FCB_INLINE int lmi_feasible(const dims_t D, const prob_t *q, int l, const int nb, const double *x)
{
    double S[MAXB * MAXB], L[MAXB * MAXB];
    if (q->norm[l]) return fcb_norm_lmi_factor(&q->nl[l], x, S, L) == 0;
    lmi_value(D, q, l, nb, x, S);
    return fcb_chol(nb, S, L) == 0;
}

#ifdef FCB_QUADRATIC
/* The quadratic objective's start: x itself if strictly feasible; else τ midway between its floor (the
 * largest b/a of the rows −a τ ≤ b, a > 0) and the largest τ keeping LMI 0 at this ΔK, found by bisection
 * (no other row involves τ alone). 0 when LMI 0 fails just above the floor (the caller's phase I). */
FCB_INLINE int tracking_start(const dims_t D, const prob_t *q, double *x, int tau_index)
{
    if (isfinite(barrier(D, q, x, 1.0, tau_index))) return 1;
    double lo = -INFINITY, hi = INFINITY;
    for (int r = 0; r < D.p; ++r) {
        if (q->nnz[r] != 1 || q->idx[r][0] != tau_index) continue;
        const double v = q->b[r] / q->val[r][0];
        if (q->val[r][0] < 0.0 && v > lo) lo = v;
        if (q->val[r][0] > 0.0 && v < hi) hi = v;
    }
    if (!isfinite(lo)) return 0;
    if (!isfinite(hi)) hi = lo + 1e3;
    double a = lo + 1e-9 * (fabs(lo) > 1.0 ? fabs(lo) : 1.0), c = hi;
    x[tau_index] = a;
    if (!(a < c) || !lmi_feasible(D, q, 0, D.nb0, x)) return 0;
    for (int k = 0; k < 40; ++k) {
        x[tau_index] = 0.5 * (a + c);
        if (lmi_feasible(D, q, 0, D.nb0, x)) a = x[tau_index];
        else c = x[tau_index];
    }
    x[tau_index] = lo + 0.5 * (a - lo);
    return isfinite(barrier(D, q, x, 1.0, tau_index));
}
#endif

/* LMI l's part of ∇φ and ∇²φ (nb passed as a constant by the callers, so its loops unroll). */
FCB_INLINE int lmi_grad_hess(const dims_t D, const prob_t *q, const int l, const int nb, const double *x, double *g,
                             double *H)
{
    const int nv = D.nv, nn = nb * nb;
    double S[MAXB * MAXB], L[MAXB * MAXB], W[MAXB * MAXB], AW[MAXV][MAXB * MAXB];
    if (q->norm[l]) return fcb_norm_lmi_grad_hess(&q->nl[l], nv, x, g, H);
    lmi_value(D, q, l, nb, x, S);
    if (fcb_chol(nb, S, L) != 0) return -1;
    fcb_chol_inverse(nb, L, W);
    if (q->sparse[l]) {
        /* tr(W F_k) = Σ_(a,b) f_ab W_ba;  tr(W F_k W F_j) = Σ_(a,b)∈F_k Σ_(c,d)∈F_j f_ab f_cd W_bc W_da */
        for (int k = 0; k < nv; ++k) {
            if (!q->fnz[l][k]) continue;
            double tr = 0.0;
            for (int e = 0; e < q->spn[l][k]; ++e) tr += q->spv[l][k][e] * W[q->spc[l][k][e] * nb + q->spr[l][k][e]];
            g[k] -= tr;
            for (int j = k; j < nv; ++j) {
                if (!q->fnz[l][j]) continue;
                double s = 0.0;
                for (int e = 0; e < q->spn[l][k]; ++e) {
                    const int a = q->spr[l][k][e], b2 = q->spc[l][k][e];
                    for (int f = 0; f < q->spn[l][j]; ++f)
                        s += q->spv[l][k][e] * q->spv[l][j][f] * W[b2 * nb + q->spr[l][j][f]] *
                             W[q->spc[l][j][f] * nb + a];
                }
                H[k * nv + j] += s;
                if (j != k) H[j * nv + k] += s;
            }
        }
        return 0;
    }
    /* dense coefficients: A_k = W F_k, tr(W F_k W F_j) = tr(A_k A_j), and B_k = A_k W for the mixed pairs;
     * rank-2 ones F_k = u e_jᵀ + e_j uᵀ: tr(W F_k) = 2 (Wu)_j and, with the same form for F_i,
     * tr(W F_k W F_i) = 2[(Wu_k)_(j_i) (Wu_i)_(j_k) + (u_kᵀ W u_i) W_(j_k j_i)], tr(W F_k W F) = 2 (W F W u_k)_(j_k) */
    int ks[MAXV], nks = 0, rs[MAXV], nrs = 0;
    double Wu[MAXV][MAXB], BW[MAXV][MAXB * MAXB];
    for (int k = 0; k < nv; ++k) {
        if (!q->fnz[l][k]) continue;
        if (q->r2[l][k]) {
            const double *u = q->r2u[l][k];
            double *wu = Wu[nrs];
            for (int r = 0; r < nb; ++r) {
                double s = 0.0;
                for (int e = 0; e < nb; ++e) s += W[r * nb + e] * u[e];
                wu[r] = s;
            }
            g[k] -= 2.0 * wu[q->r2j[l][k]];
            rs[nrs++] = k;
            continue;
        }
        const double *Fk = q->F[l] + (size_t)k * nn;
        double *Ak = AW[nks];
        double tr = 0.0;
        for (int r = 0; r < nb; ++r)
            for (int c = 0; c < nb; ++c) {
                double s = 0.0;
                for (int e = 0; e < nb; ++e) s += W[r * nb + e] * Fk[e * nb + c];
                Ak[r * nb + c] = s;
            }
        for (int r = 0; r < nb; ++r) tr += Ak[r * nb + r];
        g[k] -= tr;
        for (int r = 0; r < nb; ++r)  /* B_k = A_k W = W F_k W, for the pairs with rank-2 coefficients */
            for (int c = 0; c < nb; ++c) {
                double s = 0.0;
                for (int e = 0; e < nb; ++e) s += Ak[r * nb + e] * W[e * nb + c];
                BW[nks][r * nb + c] = s;
            }
        ks[nks++] = k;
    }
    for (int a = 0; a < nks; ++a)
        for (int b2 = a; b2 < nks; ++b2) {
            const double *Aa = AW[a], *Ab = AW[b2];
            double s = 0.0;
            for (int r = 0; r < nb; ++r)
                for (int c = 0; c < nb; ++c) s += Aa[r * nb + c] * Ab[c * nb + r];
            H[ks[a] * nv + ks[b2]] += s;
            if (b2 != a) H[ks[b2] * nv + ks[a]] += s;
        }
    for (int a = 0; a < nrs; ++a) {
        const int k = rs[a], jk = q->r2j[l][k];
        const double *uk = q->r2u[l][k];
        for (int b2 = a; b2 < nrs; ++b2) {
            const int i = rs[b2], ji = q->r2j[l][i];
            double uwu = 0.0;
            for (int r = 0; r < nb; ++r) uwu += uk[r] * Wu[b2][r];
            const double s = 2.0 * (Wu[a][ji] * Wu[b2][jk] + uwu * W[jk * nb + ji]);
            H[k * nv + i] += s;
            if (b2 != a) H[i * nv + k] += s;
        }
        for (int b2 = 0; b2 < nks; ++b2) {
            const double *B = BW[b2];  /* W F W = B (symmetric) */
            double s = 0.0;
            for (int r = 0; r < nb; ++r) s += B[jk * nb + r] * uk[r];
            H[k * nv + ks[b2]] += 2.0 * s;
            H[ks[b2] * nv + k] += 2.0 * s;
        }
    }
    return 0;
}

/* Gradient g and Hessian H (nv×nv) of φ_t at a strictly feasible x. 0 on success. */
FCB_INLINE int grad_hess(const dims_t D, const prob_t *q, const double *x, double t, int tau_index, double *g, double *H)
{
    const int nv = D.nv;
    for (int k = 0; k < nv; ++k) g[k] = 0.0;
    for (int k = 0; k < nv * nv; ++k) H[k] = 0.0;
#ifdef FCB_QUADRATIC
    if (q->quad)
        fcb_quad_grad_hess(nv, q->Qo, q->qo, x, t, g, H);
    else
#endif
    {
        for (int a = 0; a < D.nk; ++a) {
            g[a] = 2.0 * t * q->rho * x[a];
            H[a * nv + a] = 2.0 * t * q->rho;
        }
        g[tau_index] -= t;
    }
    for (int r = 0; r < D.p; ++r) {
        double s = q->b[r];
        for (int e = 0; e < q->nnz[r]; ++e) s -= q->val[r][e] * x[q->idx[r][e]];
        const double is = 1.0 / s, is2 = is * is;
        for (int e = 0; e < q->nnz[r]; ++e) {
            const int i = q->idx[r][e];
            g[i] += q->val[r][e] * is;
            for (int f = 0; f < q->nnz[r]; ++f) H[i * nv + q->idx[r][f]] += q->val[r][e] * q->val[r][f] * is2;
        }
    }
    double z[MAXD], v[MAXV];
    for (int i = 0; i < D.ns; ++i) {
        const double gi = soc_value(D, q, i, x, z);
        if (!(gi > 0.0)) return -1;
        const double *Zi = q->Z + (size_t)i * D.d * nv;
        const int zn = q->zn[i];
        const int *zc = q->zc[i];
        for (int e = 0; e < zn; ++e) {
            const int k = zc[e];
            double s = Zi[k] * z[0];
            for (int r = 1; r < D.d; ++r) s -= Zi[r * nv + k] * z[r];
            v[e] = s;
        }
        const double c1 = 4.0 / (gi * gi), c2 = 2.0 / gi;
        for (int e = 0; e < zn; ++e) {
            const int k = zc[e];
            g[k] -= c2 * v[e];
            for (int f = 0; f < zn; ++f)
                H[k * nv + zc[f]] += c1 * v[e] * v[f] - c2 * q->ZJZ[i][k * nv + zc[f]];
        }
    }
    if (lmi_grad_hess(D, q, 0, D.nb0, x, g, H) != 0 || lmi_grad_hess(D, q, 1, D.nb1, x, g, H) != 0) return -1;
    for (int k = 0; k < nv; ++k)
        if (!isfinite(g[k])) return -1;
    return 0;
}

FCB_INLINE int solve_impl(const dims_t D, const long size, const double *data, const double *opts, double *x,
                          double *info FCB_QUAD_ARG)
{
    for (long k = 0; k < size; ++k)
        if (!isfinite(data[k])) return FCB_R_INVALID;
    prob_t q;
    const int nv = D.nv;
    const double rho = opts[RO_RHO], t0 = opts[RO_T0], mu = opts[RO_MU], gap_tol = opts[RO_GAP_TOL];
    const double newton_tol = opts[RO_NEWTON_TOL], max_newton_d = opts[RO_MAX_NEWTON];
    const double tau_d = opts[RO_TAU_INDEX], loose_tol = opts[RO_LOOSE_TOL], stage_tol = opts[RO_STAGE_TOL];
    if (!(isfinite(rho) && rho >= 0.0 && isfinite(t0) && t0 > 0.0 && isfinite(mu) && mu > 1.0 &&
          isfinite(gap_tol) && gap_tol > 0.0 && isfinite(newton_tol) && newton_tol > 0.0 && max_newton_d >= 1.0 &&
          max_newton_d <= 10000.0 && tau_d >= 0.0 && tau_d < nv && isfinite(loose_tol) && loose_tol >= gap_tol &&
          isfinite(stage_tol) && stage_tol >= newton_tol))
        return FCB_R_INVALID;
    const int tau_index = (int)tau_d, max_newton = (int)max_newton_d;
    for (int k = 0; k < nv; ++k)
        if (!isfinite(x[k])) return FCB_R_INVALID;
    q.rho = rho;
    const double *A = data;
    q.b = A + (size_t)D.p * nv;
    q.Z = q.b + D.p;
    q.z0 = q.Z + (size_t)D.ns * D.d * nv;
    q.F0[0] = q.z0 + D.ns * D.d;
    q.F[0] = q.F0[0] + D.nb0 * D.nb0;
    q.F0[1] = q.F[0] + (size_t)nv * D.nb0 * D.nb0;
    q.F[1] = q.F0[1] + D.nb1 * D.nb1;
#ifdef FCB_QUADRATIC
    q.quad = quad;
    q.Qo = q.F[1] + (size_t)nv * D.nb1 * D.nb1;
    q.qo = q.Qo + (size_t)nv * nv;
    q.co = q.qo[nv];
#endif
    for (int r = 0; r < D.p; ++r) {
        q.nnz[r] = 0;
        for (int k = 0; k < nv; ++k) {
            const double a = A[r * nv + k];
            if (a == 0.0) continue;
            if (q.nnz[r] == MAXNZ) return FCB_R_INVALID;
            q.idx[r][q.nnz[r]] = k;
            q.val[r][q.nnz[r]++] = a;
        }
    }
    for (int l = 0; l < 2; ++l) {
        const int nn = NB(D, l) * NB(D, l);
        q.norm[l] = fcb_norm_lmi_detect(NB(D, l), nv, q.F0[l], q.F[l], &q.nl[l]);
        if (q.norm[l]) continue; /* its barrier needs none of the structure below */
        for (int k = 0; k < nv; ++k) {
            int nz = 0;
            for (int e = 0; e < nn; ++e) nz |= q.F[l][(size_t)k * nn + e] != 0.0;
            q.fnz[l][k] = nz;
        }
        q.sparse[l] = 1;
        for (int k = 0; k < nv && q.sparse[l]; ++k) {
            int c = 0;
            for (int e = 0; e < nn; ++e) {
                const double v = q.F[l][(size_t)k * nn + e];
                if (v == 0.0) continue;
                if (c == MAXSP) { q.sparse[l] = 0; break; }
                q.spr[l][k][c] = e / NB(D, l);
                q.spc[l][k][c] = e % NB(D, l);
                q.spv[l][k][c++] = v;
            }
            q.spn[l][k] = c;
        }
        /* rank-2 form u e_jᵀ + e_j uᵀ: F symmetric and every nonzero in row j or column j; j is then the row or
         * the column of the first nonzero, the smaller one tried first (the smallest such j) */
        const int nb = NB(D, l);
        for (int k = 0; k < nv; ++k) {
            q.r2[l][k] = 0;
            if (!q.fnz[l][k]) continue;
            const double *Fk = q.F[l] + (size_t)k * nn;
            int sym = 1, first = -1;
            for (int e = 0; e < nn && sym; ++e) {
                sym = Fk[e] == Fk[(e % nb) * nb + e / nb];
                if (first < 0 && Fk[e] != 0.0) first = e;
            }
            if (!sym || first < 0) continue;
            const int r0 = first / nb, c0 = first % nb;
            const int cand[2] = {r0 < c0 ? r0 : c0, r0 < c0 ? c0 : r0};
            for (int h = 0; h < 2 && !q.r2[l][k]; ++h) {
                const int j = cand[h];
                int ok = 1;
                for (int e = 0; e < nn && ok; ++e) ok = Fk[e] == 0.0 || e / nb == j || e % nb == j;
                if (!ok) continue;
                q.r2[l][k] = 1;
                q.r2j[l][k] = j;
                for (int r = 0; r < nb; ++r) q.r2u[l][k][r] = (r == j) ? 0.5 * Fk[j * nb + j] : Fk[r * nb + j];
            }
        }
        q.sparse_value[l] = q.sparse[l];  /* building S_l(x) sparsely pays whenever it can be done */
        /* in the Hessian, sparse pays only when the products of nonzero counts stay below the dense work */
        for (int k = 0; k < nv && q.sparse[l]; ++k)
            if (q.spn[l][k] * q.spn[l][k] > NB(D, l) * NB(D, l)) q.sparse[l] = 0;
    }
    for (int i = 0; i < D.ns; ++i) {
        const double *Zi = q.Z + (size_t)i * D.d * nv;
        q.zn[i] = 0;
        for (int k = 0; k < nv; ++k) {
            int nz = 0;
            for (int r = 0; r < D.d; ++r) nz |= Zi[r * nv + k] != 0.0;
            if (nz) q.zc[i][q.zn[i]++] = k;
        }
        for (int k = 0; k < nv; ++k)
            for (int j = 0; j < nv; ++j) {
                double s = Zi[k] * Zi[j];
                for (int r = 1; r < D.d; ++r) s -= Zi[r * nv + k] * Zi[r * nv + j];
                q.ZJZ[i][k * nv + j] = s;
            }
    }

#ifdef FCB_QUADRATIC
    if (quad && !tracking_start(D, &q, x, tau_index)) return FCB_R_INFEASIBLE_START;
    if (!quad)
#endif
    /* Start: τ below its own upper row, then decreased until LMI 0 holds strictly. */
    for (int r = 0; r < D.p; ++r)
        if (q.nnz[r] == 1 && q.idx[r][0] == tau_index && q.val[r][0] > 0.0) {
            const double cap = q.b[r] / q.val[r][0];
            if (x[tau_index] > cap - 1.0) x[tau_index] = cap - 1.0;
        }
    const double guess = x[tau_index];
#ifdef FCB_QUADRATIC
    if (!quad)
#endif
    for (int k = 0; k < 64 && !lmi_feasible(D, &q, 0, D.nb0, x); ++k) x[tau_index] = guess - ldexp(1.0, k);
    if (!isfinite(barrier(D, &q, x, 1.0, tau_index))) return FCB_R_INFEASIBLE_START;

    const double nu = (double)D.p + 2.0 * D.ns + D.nb0 + D.nb1;
    double t = t0, g[MAXV], H[MAXV * MAXV], Lh[MAXV * MAXV], dx[MAXV], xn[MAXV], xc[MAXV], lam2 = 0.0;
    double t_c = 0.0; /* t of the last centred point xc (0: none yet) */
    int newton = 0, outer = 0, status = FCB_R_MAX_ITER;
    for (;;) {
        /* intermediate stages are centred loosely (stage_tol), the last one, whose t already meets
         * the gap test at the current objective, to newton_tol */
        const double f_now = objective(D, &q, x, tau_index);
        const int last = nu / t <= gap_tol * (fabs(f_now) > 1.0 ? fabs(f_now) : 1.0);
        const double ctol = last ? newton_tol : stage_tol;
        /* centering: Newton on φ_t; in the full-step phase, no progress in 3 steps counts as centred
         * (the rounding floor of the decrement at large t) */
        double lam2_prev = INFINITY;
        int flat = 0;
        /* φ_t(x) of the last damped step's accepted point, which is this x at this t (the same function of the
         * same arguments: the same bits as evaluating it again) */
        double phi_x = INFINITY;
        int phi_known = 0;
        for (;;) {
            if (newton >= max_newton) goto done;
            if (grad_hess(D, &q, x, t, tau_index, g, H) != 0 || fcb_chol_newton(nv, H, Lh) != 0) {
                status = FCB_R_NUMERICAL;
                goto done;
            }
            for (int k = 0; k < nv; ++k) dx[k] = -g[k];
            fcb_chol_solve(nv, Lh, dx);
            lam2 = 0.0;
            for (int k = 0; k < nv; ++k) lam2 -= g[k] * dx[k];
            ++newton;
            if (!(lam2 >= 0.0) || !isfinite(lam2)) { status = FCB_R_NUMERICAL; goto done; }
            if (0.5 * lam2 <= ctol) break;
            if (lam2 <= 0.04) {
                flat = lam2 > 0.25 * lam2_prev ? flat + 1 : 0;
                if (flat >= 3) break;
            }
            lam2_prev = lam2;
            const int damped = lam2 > 0.04;  /* decrement ≥ 0.2: Armijo on φ_t, else the full step */
            /* a long step first tries 4/(1 + λ), four times the damped Newton step that self-concordance
             * guarantees to be feasible and decreasing: far from the centre, halving from 1 costs
             * a barrier evaluation per halving */
            const double lam = sqrt(lam2);
            double alpha = lam > 3.0 ? 4.0 / (1.0 + lam) : 1.0, phi_new = INFINITY;
            for (int h = 0; h < 60; ++h, alpha *= 0.5) {
                for (int k = 0; k < nv; ++k) xn[k] = x[k] + alpha * dx[k];
                phi_new = barrier_eval(D, &q, xn, t, tau_index, damped);
                if (isfinite(phi_new)) break;
            }
            if (!isfinite(phi_new)) { status = FCB_R_NUMERICAL; goto done; }
            if (damped) {
                const double phi = phi_known ? phi_x : barrier(D, &q, x, t, tau_index);
                int h = 0;
                while (phi_new > phi - 0.25 * alpha * lam2 && h++ < 60) {
                    alpha *= 0.5;
                    for (int k = 0; k < nv; ++k) xn[k] = x[k] + alpha * dx[k];
                    phi_new = barrier(D, &q, xn, t, tau_index);
                }
                if (h > 60 || alpha < 1e-14) break;  /* rounding: this t is as centred as it gets */
            }
            for (int k = 0; k < nv; ++k) x[k] = xn[k];
            phi_known = damped;  /* a full step evaluated no φ (only the interior test) */
            phi_x = phi_new;
        }
        ++outer;
        for (int k = 0; k < nv; ++k) xc[k] = x[k];
        t_c = t;
        const double f = objective(D, &q, x, tau_index);
        if (nu / t <= gap_tol * (fabs(f) > 1.0 ? fabs(f) : 1.0)) { status = FCB_R_SOLVED; break; }
        /* predictor along the central path x*(t): t∇f0 + ∇B = 0 gives (d/dt) x*(t) = −H_t⁻¹∇f0, with H_t the
         * Hessian just factored at this x. Near the optimum x*(t) − x* ∝ 1/t, so the point at μt is the tangent
         * extrapolated in 1/t: a step of (1 − 1/μ)t along it (the step (μ − 1)t of extrapolating in t overshoots
         * μ-fold, and its halvings cost a barrier evaluation each), halved until strictly feasible and lowering φ
         * at the new t (else no predictor: the centring starts from x as before) */
#ifdef FCB_QUADRATIC
        if (q.quad)
            fcb_quad_descent(nv, q.Qo, q.qo, x, dx);
        else
#endif
        {
            for (int k = 0; k < nv; ++k) dx[k] = 0.0;
            for (int a = 0; a < D.nk; ++a) dx[a] = -2.0 * rho * x[a];
            dx[tau_index] += 1.0;
        }
        fcb_chol_solve(nv, Lh, dx);
        const double t_new = t * mu, phi0 = barrier(D, &q, x, t_new, tau_index);
        double step = t - t / mu;
        for (int h = 0; h < 30; ++h, step *= 0.5) {
            for (int k = 0; k < nv; ++k) xn[k] = x[k] + step * dx[k];
            if (barrier(D, &q, xn, t_new, tau_index) < phi0) {
                for (int k = 0; k < nv; ++k) x[k] = xn[k];
                break;
            }
        }
        t = t_new;
    }
done:
    if (status != FCB_R_SOLVED && t_c > 0.0 &&
        nu / t_c <= loose_tol * (fabs(objective(D, &q, xc, tau_index)) > 1.0 ? fabs(objective(D, &q, xc, tau_index)) : 1.0)) {
        for (int k = 0; k < nv; ++k) x[k] = xc[k];
        t = t_c;
        status = FCB_R_ALMOST;
    }
    info[RI_NEWTON] = newton;
    info[RI_OUTER] = outer;
    info[RI_GAP] = nu / t;
    info[RI_T] = t;
    info[RI_DECREMENT] = lam2;
    for (int k = 0; k < nv; ++k)
        if (!isfinite(x[k])) return FCB_R_NUMERICAL;
    return status;
}

#ifndef FCB_QUADRATIC
int fcb_region_solve(const int *dims, const double *data, const double *opts, double *x, double *info)
{
    if (!dims || !data || !opts || !x || !info) return FCB_R_INVALID;
    for (int k = 0; k < RI_COUNT; ++k) info[k] = 0.0;
    const long size = fcb_region_data_size(dims);
    if (size < 0) return FCB_R_INVALID;
    const dims_t D = {dims[D_NV], dims[D_NK], dims[D_P], dims[D_NS], dims[D_D], dims[D_NB0], dims[D_NB1]};
    return solve_impl(D, size, data, opts, x, info);
}
#endif
