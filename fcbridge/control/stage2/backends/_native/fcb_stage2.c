/* Tailored interior-point solver for the sound stage-2 problem (docs/design.md §4–5), compiled C.
 *
 *     maximise    τ − ρ‖ΔK‖_F²
 *     subject to  S = −(H + G ΔK + ΔKᵀ Gᵀ + τ P) ⪰ 0        (N×N LMI)
 *                 |ΔK_ij| ≤ δ,   τ ≤ τ_max
 *
 * Variables x = (vec_r(ΔK), τ), n = m·N + 1, row-major: x[i·N + j] = ΔK_ij, x[m·N] = τ (the
 * layout of clarabel_backend.py). As a minimisation: ½ xᵀQx + qᵀx with Q = 2ρ I on ΔK, q = −e_τ;
 * linear slacks s = b − A x ≥ 0 (rows +ΔK_a ≤ δ, −ΔK_a ≤ δ, τ ≤ τ_max; p = 2mN + 1 of them) and
 * the LMI slack S = −H − F(x), F(x) = Σ_k x_k F_k, F_ij = g_i e_jᵀ + e_j g_iᵀ (g_i = G[:, i]),
 * F_τ = P.
 *
 * Method: primal-dual path following on the log-barrier central path (s∘z = μ, SZ = μI) with
 * Mehrotra's predictor-corrector and the HKM direction. The primal iterate starts strictly
 * feasible (ΔK = 0, τ below −λ_max(P^-½ H P^-½) by a Gershgorin bound) and stays so: every step
 * is cut to a fraction of the distance to the boundary, found by Cholesky tests, and S and s are
 * recomputed from x (never accumulated). Each iteration solves one n×n Newton system (the Schur
 * complement) twice, with
 *
 *     (Q + Aᵀ diag(z/s) A + M) Δx = −(Qx + q) − Aᵀ((σμ − c)/s) − 𝓕ᵀ((σμI − C) S⁻¹)
 *     M_kl = tr(F_k Z F_l S⁻¹)     (symmetric positive definite)
 *
 * where 𝓕ᵀ(X)_k = tr(F_k X), c = Δs_aff∘Δz_aff and C = ΔZ_aff ΔS_aff (zero in the predictor).
 * For ΔK entries, with V_W = S⁻¹G, V_Z = ZG, U_W = GᵀS⁻¹G, U_Z = GᵀZG:
 *
 *     M_(ij),(kl) = (V_Z)_jk (V_W)_li + (V_Z)_li (V_W)_jk + Z_jl (U_W)_ki + (U_Z)_ik (S⁻¹)_lj
 *     M_(ij),τ    = ((Y + Yᵀ) G)_ji,  Y = Z P S⁻¹;     M_ττ = tr(P Z P S⁻¹)
 *
 * The output x is strictly inside the LMI (by ≈ the final μ/‖Z‖, around 1e-10), so a caller
 * verifying it independently sees a small positive margin.
 *
 * Plain C99 with no Python API: the library is loaded with ctypes, so building it needs only a C
 * compiler, not the Python headers. Matrices are dense row-major doubles; all scratch memory is
 * the caller's `work` buffer of fcb_stage2_work_size(N, m) doubles. No allocation, no I/O,
 * reentrant.
 */

#include <math.h>
#include <stddef.h>

#if defined(__GNUC__) || defined(__clang__)
#define FCB_INLINE static inline __attribute__((always_inline))
#endif
#include "fcb_linalg.h"

#define FCB_STAGE2_ABI 2

/* The solver body is written once for general (N, m) and instantiated twice: for (4, 2), the
 * fixed-wing problem, where the compiler sees constant sizes and unrolls the small loops, and
 * for any other size. */

/* Return codes. */
#define FCB_SOLVED 0    /* gap and dual residual below tolerance */
#define FCB_MAX_ITER 1  /* iteration budget exhausted */
#define FCB_NUMERICAL 2 /* a factorisation failed or no step could be taken */
#define FCB_INVALID 3   /* bad sizes, non-finite or non-symmetric data, bad options */
#define FCB_ALMOST 4    /* stopped early, but the gap and residual meet the loose tolerance */

/* Options vector. */
enum { OPT_DELTA, OPT_RHO, OPT_TAU_MAX, OPT_GAP_TOL, OPT_FEAS_TOL, OPT_MAX_ITER, OPT_STEP_FRACTION,
       OPT_LOOSE_TOL, OPT_COUNT };
/* Info vector. */
enum { INFO_ITER, INFO_GAP, INFO_DRES, INFO_SIGMA, INFO_ALPHA, INFO_COUNT };

int fcb_stage2_abi_version(void) { return FCB_STAGE2_ABI; }
int fcb_stage2_n_options(void) { return OPT_COUNT; }
int fcb_stage2_n_info(void) { return INFO_COUNT; }

long fcb_stage2_work_size(int N, int m)
{
    if (N < 1 || m < 1) return -1;
    long n = (long)m * N + 1, p = 2L * m * N + 1;
    /* 16 N×N, 3 N×m, 2 m×m, 1 n×n (+1 factor), 6 n, 6 p */
    return 16L * N * N + 3L * N * m + 2L * m * m + 2L * n * n + 6L * n + 6L * p;
}

/* Li = L⁻¹ for lower-triangular L (N×N). */
FCB_INLINE void tri_inv(int N, const double *L, double *Li)
{
    for (int j = 0; j < N; ++j) {
        for (int i = 0; i < j; ++i) Li[i * N + j] = 0.0;
        Li[j * N + j] = 1.0 / L[j * N + j];
        for (int i = j + 1; i < N; ++i) {
            double s = 0.0;
            for (int k = j; k < i; ++k) s -= L[i * N + k] * Li[k * N + j];
            Li[i * N + j] = s / L[i * N + i];
        }
    }
}

/* W = Liᵀ Li = (L Lᵀ)⁻¹. */
FCB_INLINE void inv_from_tri_inv(int N, const double *Li, double *W)
{
    for (int r = 0; r < N; ++r)
        for (int c = r; c < N; ++c) {
            double s = 0.0;
            for (int k = (r > c ? r : c); k < N; ++k) s += Li[k * N + r] * Li[k * N + c];
            W[r * N + c] = s;
            W[c * N + r] = s;
        }
}

/* C = A B for N×N matrices. */
FCB_INLINE void matmul(int N, const double *A, const double *B, double *C)
{
    for (int r = 0; r < N; ++r)
        for (int c = 0; c < N; ++c) {
            double s = 0.0;
            for (int k = 0; k < N; ++k) s += A[r * N + k] * B[k * N + c];
            C[r * N + c] = s;
        }
}

/* out = F(x) = G ΔK + ΔKᵀ Gᵀ + τ P (symmetric N×N). */
FCB_INLINE void lmi_map(int N, int m, const double *G, const double *P, const double *x, double *out)
{
    const double tau = x[m * N];
    for (int r = 0; r < N; ++r)
        for (int c = r; c < N; ++c) {
            double s = tau * P[r * N + c];
            for (int i = 0; i < m; ++i) s += G[r * m + i] * x[i * N + c] + G[c * m + i] * x[i * N + r];
            out[r * N + c] = s;
            out[c * N + r] = s;
        }
}

/* out_k = tr(F_k X) for any N×N X: for ΔK_ij, ((X + Xᵀ) G)_ji; for τ, tr(P X). */
FCB_INLINE void lmi_adjoint(int N, int m, const double *G, const double *P, const double *X, double *out)
{
    for (int i = 0; i < m; ++i)
        for (int j = 0; j < N; ++j) {
            double s = 0.0;
            for (int r = 0; r < N; ++r) s += (X[j * N + r] + X[r * N + j]) * G[r * m + i];
            out[i * N + j] = s;
        }
    double t = 0.0;
    for (int r = 0; r < N; ++r)
        for (int c = 0; c < N; ++c) t += P[r * N + c] * X[c * N + r];
    out[m * N] = t;
}

/* Largest α ≤ cap with X + α dX ⪰ 0, given Li = L⁻¹ for X = L Lᵀ ≻ 0: with T = Li dX Liᵀ this is
 * I + α T ⪰ 0. Gershgorin gives a feasible lower bound and the diagonal an upper bound; ten
 * bisection steps with Cholesky tests close the gap to 1e-3 of it. The result is feasible. */
FCB_INLINE double psd_step(int N, const double *Li, const double *dX, double cap, double *T, double *A, double *La)
{
    for (int r = 0; r < N; ++r)
        for (int c = 0; c < N; ++c) {
            double s = 0.0;
            for (int k = 0; k <= r; ++k) s += Li[r * N + k] * dX[k * N + c];
            A[r * N + c] = s;
        }
    double gmin = INFINITY, dmin = INFINITY;
    for (int r = 0; r < N; ++r) {
        double off = 0.0;
        for (int c = 0; c < N; ++c) {
            double s = 0.0;
            for (int k = 0; k <= c; ++k) s += A[r * N + k] * Li[c * N + k];
            T[r * N + c] = s;
            if (c != r) off += fabs(s);
        }
        if (T[r * N + r] - off < gmin) gmin = T[r * N + r] - off;
        if (T[r * N + r] < dmin) dmin = T[r * N + r];
    }
    if (!isfinite(gmin)) return 0.0;
    if (gmin >= 0.0) return cap;
    double lo = -1.0 / gmin;
    if (lo >= cap) return cap;
    double hi = dmin < 0.0 ? -1.0 / dmin : cap;
    if (hi > cap) {
        /* is the cap itself feasible? */
        for (int r = 0; r < N; ++r)
            for (int c = 0; c < N; ++c) A[r * N + c] = (r == c ? 1.0 : 0.0) + cap * T[r * N + c];
        if (fcb_chol(N, A, La) == 0) return cap;
        hi = cap;
    }
    for (int it = 0; it < 10; ++it) {
        const double mid = 0.5 * (lo + hi);
        for (int r = 0; r < N; ++r)
            for (int c = 0; c < N; ++c) A[r * N + c] = (r == c ? 1.0 : 0.0) + mid * T[r * N + c];
        if (fcb_chol(N, A, La) == 0) lo = mid; else hi = mid;
    }
    return lo;
}

/* Largest α ≤ cap with v + α dv ≥ 0 (v > 0). */
FCB_INLINE double lin_step(int p, const double *v, const double *dv, double cap)
{
    double a = cap;
    for (int k = 0; k < p; ++k)
        if (dv[k] < 0.0 && -v[k] / dv[k] < a) a = -v[k] / dv[k];
    return a;
}

/* Linear slacks s = b − A x: [δ − ΔK_a], [δ + ΔK_a], [τ_max − τ]. */
FCB_INLINE void lin_slacks(int nk, double delta, double tau_max, const double *x, double *s)
{
    for (int a = 0; a < nk; ++a) {
        s[a] = delta - x[a];
        s[nk + a] = delta + x[a];
    }
    s[2 * nk] = tau_max - x[nk];
}

FCB_INLINE int solve_impl(const int N, const int m, const double *P, const double *H, const double *G,
                          const double *opts, double *x, double *info, double *work)
{
    if (N < 1 || m < 1 || !P || !H || !G || !opts || !x || !info || !work) return FCB_INVALID;
    const int nk = m * N, n = nk + 1, p = 2 * nk + 1, NN = N * N;
    for (int k = 0; k < INFO_COUNT; ++k) info[k] = 0.0;

    const double delta = opts[OPT_DELTA], rho = opts[OPT_RHO], tau_max = opts[OPT_TAU_MAX];
    const double gap_tol = opts[OPT_GAP_TOL], feas_tol = opts[OPT_FEAS_TOL], eta = opts[OPT_STEP_FRACTION];
    const double loose_tol = opts[OPT_LOOSE_TOL], max_iter_d = opts[OPT_MAX_ITER];
    if (!(isfinite(delta) && delta > 0.0 && isfinite(rho) && rho >= 0.0 && isfinite(tau_max) &&
          isfinite(gap_tol) && gap_tol > 0.0 && isfinite(feas_tol) && feas_tol > 0.0 && isfinite(eta) &&
          eta > 0.0 && eta < 1.0 && isfinite(loose_tol) && loose_tol >= gap_tol && loose_tol >= feas_tol &&
          max_iter_d >= 1.0 && max_iter_d <= 1000.0))
        return FCB_INVALID;
    const int max_iter = (int)max_iter_d;

    /* Data checks: finite everywhere, H and P symmetric to rounding. */
    double hscale = 1.0, pscale = 1.0;
    for (int k = 0; k < NN; ++k) {
        if (!isfinite(H[k]) || !isfinite(P[k])) return FCB_INVALID;
        if (fabs(H[k]) > hscale) hscale = fabs(H[k]);
        if (fabs(P[k]) > pscale) pscale = fabs(P[k]);
    }
    for (int k = 0; k < N * m; ++k)
        if (!isfinite(G[k])) return FCB_INVALID;
    for (int r = 0; r < N; ++r)
        for (int c = r + 1; c < N; ++c)
            if (fabs(H[r * N + c] - H[c * N + r]) > 1e-9 * hscale ||
                fabs(P[r * N + c] - P[c * N + r]) > 1e-9 * pscale)
                return FCB_INVALID;

    double *w = work;
#define TAKE(name, size) double *name = w; w += (size)
    TAKE(Lp, NN); TAKE(S, NN); TAKE(L, NN); TAKE(Li, NN); TAKE(W, NN); TAKE(Z, NN); TAKE(Lz, NN);
    TAKE(Lzi, NN); TAKE(dSa, NN); TAKE(dZa, NN); TAKE(dS, NN); TAKE(dZ, NN); TAKE(T1, NN); TAKE(T2, NN);
    TAKE(T3, NN); TAKE(Xc, NN);
    TAKE(VW, N * m); TAKE(VZ, N * m); TAKE(YG, N * m);
    TAKE(UW, m * m); TAKE(UZ, m * m);
    TAKE(M, n * n); TAKE(Lm, n * n);
    TAKE(rhs, n); TAKE(dxa, n); TAKE(dx, n); TAKE(adj, n); TAKE(rd, n); TAKE(xbest, n);
    TAKE(s, p); TAKE(z, p); TAKE(dsa, p); TAKE(dza, p); TAKE(ds, p); TAKE(dz, p);
#undef TAKE

    /* Strictly feasible start: ΔK = 0, τ0 = −(Gershgorin bound on λ_max(Lp⁻¹ H Lp⁻ᵀ)) − 1, so
     * that S = −H − τ0 P ⪰ P ≻ 0; τ0 < τ_max as well. */
    if (fcb_chol(N, P, Lp) != 0) return FCB_INVALID;
    tri_inv(N, Lp, Li);
    for (int r = 0; r < N; ++r)
        for (int c = 0; c < N; ++c) {
            double acc = 0.0;
            for (int k = 0; k <= r; ++k) acc += Li[r * N + k] * H[k * N + c];
            T1[r * N + c] = acc;
        }
    double gersh = -INFINITY;
    for (int r = 0; r < N; ++r) {
        double off = 0.0, diag = 0.0;
        for (int c = 0; c < N; ++c) {
            double acc = 0.0;
            for (int k = 0; k <= c; ++k) acc += T1[r * N + k] * Li[c * N + k];
            if (c == r) diag = acc; else off += fabs(acc);
        }
        if (diag + off > gersh) gersh = diag + off;
    }
    for (int a = 0; a < nk; ++a) x[a] = 0.0;
    x[nk] = -gersh - 1.0;
    if (x[nk] > tau_max - 1.0) x[nk] = tau_max - 1.0;
    lin_slacks(nk, delta, tau_max, x, s);
    lmi_map(N, m, G, P, x, S);
    for (int k = 0; k < NN; ++k) S[k] = -H[k] - S[k];
    if (fcb_chol(N, S, L) != 0) return FCB_NUMERICAL;  /* only with overflow-sized data */
    tri_inv(N, L, Li);
    inv_from_tri_inv(N, Li, W);

    /* Dual start on the central path of μ0 = 1/tr(P S⁻¹): Z = μ0 S⁻¹, z = μ0/s, which makes
     * tr(PZ) = 1, the value the τ row of the dual residual asks for. */
    double trPW = 0.0;
    for (int k = 0; k < NN; ++k) trPW += P[k] * W[k];
    const double mu0 = trPW > 0.0 ? 1.0 / trPW : 1.0;
    for (int k = 0; k < NN; ++k) Z[k] = mu0 * W[k];
    for (int k = 0; k < p; ++k) z[k] = mu0 / s[k];

    const double theta = (double)N + (double)p;
    int status = FCB_MAX_ITER, iter = 0, have_best = 0, stalls = 0;
    double gap = INFINITY, dres = INFINITY, sigma = 0.0, alpha = 0.0, best = INFINITY;
    for (;; ++iter) {
        /* residuals: r_d = Qx + q + Aᵀz + 𝓕ᵀ(Z); gap = ⟨S, Z⟩ + sᵀz */
        lmi_adjoint(N, m, G, P, Z, adj);
        double obj = -x[nk];
        dres = 0.0;
        for (int a = 0; a < nk; ++a) {
            rd[a] = 2.0 * rho * x[a] + z[a] - z[nk + a] + adj[a];
            obj += rho * x[a] * x[a];
            if (fabs(rd[a]) > dres) dres = fabs(rd[a]);
        }
        rd[nk] = -1.0 + z[2 * nk] + adj[nk];
        if (fabs(rd[nk]) > dres) dres = fabs(rd[nk]);
        gap = 0.0;
        for (int k = 0; k < NN; ++k) gap += S[k] * Z[k];
        for (int k = 0; k < p; ++k) gap += s[k] * z[k];
        const double gscale = fabs(obj) > 1.0 ? fabs(obj) : 1.0;
        if (!(isfinite(gap) && isfinite(dres))) { status = FCB_NUMERICAL; break; }
        if (gap <= gap_tol * gscale && dres <= feas_tol) { status = FCB_SOLVED; break; }
        /* Near the end rounding in z/s and S⁻¹ can make the residuals grow again (a box bound or
         * a degenerate face active with ρ = 0): remember the best iterate that meets the loose
         * tolerance, and return it if the run ends without meeting the tight one. */
        if (gap <= loose_tol * gscale && dres <= loose_tol) {
            const double merit = gap / (gap_tol * gscale) > dres / feas_tol ? gap / (gap_tol * gscale)
                                                                             : dres / feas_tol;
            if (merit < best) {
                best = merit;
                have_best = 1;
                for (int a = 0; a < n; ++a) xbest[a] = x[a];
            }
        }
        if (iter >= max_iter || stalls >= 3) { status = stalls >= 3 ? FCB_NUMERICAL : FCB_MAX_ITER; break; }
        const double mu = gap / theta;

        /* Z's factor (for its step length) */
        if (fcb_chol(N, Z, Lz) != 0) { status = FCB_NUMERICAL; break; }
        tri_inv(N, Lz, Lzi);

        /* Schur complement M (HKM), plus Q + Aᵀ diag(z/s) A on the diagonal */
        for (int r = 0; r < N; ++r)
            for (int i = 0; i < m; ++i) {
                double sw = 0.0, sz = 0.0;
                for (int k = 0; k < N; ++k) {
                    sw += W[r * N + k] * G[k * m + i];
                    sz += Z[r * N + k] * G[k * m + i];
                }
                VW[r * m + i] = sw;
                VZ[r * m + i] = sz;
            }
        for (int i = 0; i < m; ++i)
            for (int k = 0; k < m; ++k) {
                double uw = 0.0, uz = 0.0;
                for (int r = 0; r < N; ++r) {
                    uw += G[r * m + i] * VW[r * m + k];
                    uz += G[r * m + i] * VZ[r * m + k];
                }
                UW[i * m + k] = uw;
                UZ[i * m + k] = uz;
            }
        matmul(N, Z, P, T1);   /* ZP */
        matmul(N, T1, W, T2);  /* Y = Z P W */
        matmul(N, P, W, T3);   /* PW */
        double mtt = 0.0;      /* tr(P Z P W) = Σ_rc (PZ)_rc (PW)_cr, and PZ = (ZP)ᵀ */
        for (int r = 0; r < N; ++r)
            for (int c = 0; c < N; ++c) mtt += T1[c * N + r] * T3[c * N + r];
        for (int r = 0; r < N; ++r)
            for (int i = 0; i < m; ++i) {
                double acc = 0.0;
                for (int k = 0; k < N; ++k) acc += (T2[r * N + k] + T2[k * N + r]) * G[k * m + i];
                YG[r * m + i] = acc;
            }
        for (int i = 0; i < m; ++i)
            for (int j = 0; j < N; ++j) {
                const int a = i * N + j;
                for (int k = i; k < m; ++k)
                    for (int l = (k == i ? j : 0); l < N; ++l) {
                        const int b = k * N + l;
                        const double h = VZ[j * m + k] * VW[l * m + i] + VZ[l * m + i] * VW[j * m + k] +
                                         Z[j * N + l] * UW[k * m + i] + UZ[i * m + k] * W[l * N + j];
                        M[a * n + b] = h;
                        M[b * n + a] = h;
                    }
                M[a * n + a] += 2.0 * rho + z[a] / s[a] + z[nk + a] / s[nk + a];
                M[a * n + nk] = YG[j * m + i];
                M[nk * n + a] = YG[j * m + i];
            }
        M[nk * n + nk] = mtt + z[2 * nk] / s[2 * nk];
        if (fcb_chol_newton(n, M, Lm) != 0) { status = FCB_NUMERICAL; break; }

        /* predictor (affine scaling, σ = 0): rhs = −(Qx + q) */
        for (int a = 0; a < nk; ++a) dxa[a] = -2.0 * rho * x[a];
        dxa[nk] = 1.0;
        fcb_chol_solve(n, Lm, dxa);
        for (int a = 0; a < nk; ++a) { dsa[a] = -dxa[a]; dsa[nk + a] = dxa[a]; }
        dsa[2 * nk] = -dxa[nk];
        for (int k = 0; k < p; ++k) dza[k] = -z[k] - z[k] / s[k] * dsa[k];
        lmi_map(N, m, G, P, dxa, dSa);
        for (int k = 0; k < NN; ++k) dSa[k] = -dSa[k];
        matmul(N, Z, dSa, T1);
        matmul(N, T1, W, T2);  /* Z ΔS W */
        for (int r = 0; r < N; ++r)
            for (int c = 0; c < N; ++c) dZa[r * N + c] = -Z[r * N + c] - 0.5 * (T2[r * N + c] + T2[c * N + r]);
        double aa = lin_step(p, s, dsa, 1.0);
        aa = lin_step(p, z, dza, aa);
        aa = psd_step(N, Li, dSa, aa, T1, T2, T3);
        aa = psd_step(N, Lzi, dZa, aa, T1, T2, T3);
        double gap_aff = 0.0;
        for (int k = 0; k < NN; ++k) gap_aff += (S[k] + aa * dSa[k]) * (Z[k] + aa * dZa[k]);
        for (int k = 0; k < p; ++k) gap_aff += (s[k] + aa * dsa[k]) * (z[k] + aa * dza[k]);
        sigma = gap_aff / gap;
        sigma = sigma < 0.0 ? 0.0 : (sigma > 1.0 ? 1.0 : sigma * sigma * sigma);
        const double smu = sigma * mu;

        /* corrector: rhs = −(Qx + q) − Aᵀ((σμ − Δs_aff∘Δz_aff)/s) − 𝓕ᵀ((σμI − ΔZ_aff ΔS_aff) W) */
        matmul(N, dZa, dSa, T1);
        for (int k = 0; k < NN; ++k) T1[k] = -T1[k];
        for (int r = 0; r < N; ++r) T1[r * N + r] += smu;
        matmul(N, T1, W, Xc);  /* X = (σμI − C) W */
        lmi_adjoint(N, m, G, P, Xc, adj);
        for (int k = 0; k < p; ++k) dz[k] = (smu - dsa[k] * dza[k]) / s[k];  /* scratch: v */
        for (int a = 0; a < nk; ++a) rhs[a] = -2.0 * rho * x[a] - (dz[a] - dz[nk + a]) - adj[a];
        rhs[nk] = 1.0 - dz[2 * nk] - adj[nk];
        for (int a = 0; a < n; ++a) dx[a] = rhs[a];
        fcb_chol_solve(n, Lm, dx);
        for (int a = 0; a < nk; ++a) { ds[a] = -dx[a]; ds[nk + a] = dx[a]; }
        ds[2 * nk] = -dx[nk];
        for (int k = 0; k < p; ++k) dz[k] = dz[k] - z[k] - z[k] / s[k] * ds[k];
        lmi_map(N, m, G, P, dx, dS);
        for (int k = 0; k < NN; ++k) dS[k] = -dS[k];
        matmul(N, Z, dS, T1);
        matmul(N, T1, W, T2);  /* Z ΔS W */
        for (int r = 0; r < N; ++r)
            for (int c = 0; c < N; ++c)
                dZ[r * N + c] = 0.5 * (Xc[r * N + c] + Xc[c * N + r]) - Z[r * N + c] -
                                0.5 * (T2[r * N + c] + T2[c * N + r]);

        /* step: a fraction η of the way to the boundary, at most a full step */
        double am = lin_step(p, s, ds, 1.0 / eta);
        am = lin_step(p, z, dz, am);
        am = psd_step(N, Li, dS, am, T1, T2, T3);
        am = psd_step(N, Lzi, dZ, am, T1, T2, T3);
        alpha = eta * am;
        if (alpha > 1.0) alpha = 1.0;
        if (!(alpha > 0.0)) { status = FCB_NUMERICAL; break; }
        stalls = alpha < 1e-6 ? stalls + 1 : 0;
        /* primal: x moves, s and S are recomputed from it; rounding can still put S just outside
         * the cone, in which case the step is halved (a handful of times at most) */
        int ok = 0;
        for (int tries = 0; tries < 8; ++tries, alpha *= 0.5) {
            for (int a = 0; a < n; ++a) rhs[a] = x[a] + alpha * dx[a];
            lin_slacks(nk, delta, tau_max, rhs, ds);
            int pos = 1;
            for (int k = 0; k < p; ++k) pos &= ds[k] > 0.0;
            if (!pos) continue;
            lmi_map(N, m, G, P, rhs, T1);
            for (int k = 0; k < NN; ++k) T1[k] = -H[k] - T1[k];
            if (fcb_chol(N, T1, L) != 0) continue;
            ok = 1;
            break;
        }
        if (!ok) { status = FCB_NUMERICAL; break; }
        for (int a = 0; a < n; ++a) x[a] = rhs[a];
        for (int k = 0; k < p; ++k) s[k] = ds[k];
        for (int k = 0; k < NN; ++k) S[k] = T1[k];
        for (int k = 0; k < p; ++k) z[k] += alpha * dz[k];
        for (int r = 0; r < N; ++r)
            for (int c = r; c < N; ++c) {
                const double v = Z[r * N + c] + alpha * 0.5 * (dZ[r * N + c] + dZ[c * N + r]);
                Z[r * N + c] = v;
                Z[c * N + r] = v;
            }
        tri_inv(N, L, Li);
        inv_from_tri_inv(N, Li, W);
    }
    if (status != FCB_SOLVED && have_best) {
        for (int a = 0; a < n; ++a) x[a] = xbest[a];
        status = FCB_ALMOST;
    }
    info[INFO_ITER] = iter;
    info[INFO_GAP] = gap;
    info[INFO_DRES] = dres;
    info[INFO_SIGMA] = sigma;
    info[INFO_ALPHA] = alpha;
    for (int a = 0; a < n; ++a)
        if (!isfinite(x[a])) return FCB_NUMERICAL;
    return status;
}

int fcb_stage2_solve(int N, int m, const double *P, const double *H, const double *G, const double *opts,
                     double *x, double *info, double *work)
{
    if (N == 4 && m == 2) return solve_impl(4, 2, P, H, G, opts, x, info, work);
    return solve_impl(N, m, P, H, G, opts, x, info, work);
}
