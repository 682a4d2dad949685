/* The log-det barrier of a norm-bound LMI through its Schur complement, for the compiled region solvers.
 *
 * An LMI S(x) = F0 + Σ_k x_k F_k of size nb = m + n has the norm-bound form when
 *
 *     S(x) = [[a I_m, M(x)], [M(x)ᵀ, b I_n]],   M(x) = M0 + Σ_k x_k v_k e_(r_k) e_(c_k)ᵀ,   a, b > 0, m ≤ n
 *
 * (each F_k zero or one symmetric pair of equal entries in the off-diagonal block): ‖M(x)‖₂ ≤ √(ab), the
 * stage-2 bound [[k I, K + ΔK], [·, k I]] ⪰ 0. Then det S = b^(n−m) det Y with Y = ab I_m − M Mᵀ, and
 * S ≻ 0 ⇔ Y ≻ 0, so −log det S = −log det Y − (n − m) log b: the same barrier up to a constant, from an m×m
 * Cholesky instead of an nb×nb one. With G = Y⁻¹ and V = G M,
 *
 *     ∂/∂M_ij (−log det Y) = 2 V_ij
 *     ∂²/∂M_ij ∂M_pq      = 2 [G_pi (δ_jq + (Mᵀ V)_jq) + V_pj V_iq]
 *
 * and the chain rule through M_(r_k c_k) = … + v_k x_k gives the x-gradient and Hessian.
 *
 * Needs MAXV and MAXB (the solver's variable and LMI size limits) defined before inclusion, and fcb_linalg.h.
 */

#ifndef FCB_NORM_LMI_H
#define FCB_NORM_LMI_H

#include <math.h>
#include <stddef.h>

#include "fcb_linalg.h"

typedef struct {
    int m, n, cnt;           /* M is m×n; cnt variables enter it */
    double ab;               /* a·b: Y = ab I − M Mᵀ */
    double M0[MAXB * MAXB];  /* m×n, row-major */
    int var[MAXV], row[MAXV], col[MAXV];
    double val[MAXV];        /* M_(row, col) += val · x_var */
} fcb_norm_lmi;

/* The split m of F0, F (nb×nb, nv coefficients) into the norm-bound form: 1 and nl filled, or 0. */
FCB_INLINE int fcb_norm_lmi_split(int nb, int nv, int m, const double *F0, const double *F, fcb_norm_lmi *nl)
{
    const int n = nb - m, nn = nb * nb;
    const double a = F0[0], b = F0[m * nb + m];
    if (!(a > 0.0 && b > 0.0 && isfinite(a * b))) return 0;
    for (int r = 0; r < nb; ++r)
        for (int c = 0; c < nb; ++c) {
            const double v = F0[r * nb + c];
            if ((r < m) == (c < m)) {
                if (v != (r == c ? (r < m ? a : b) : 0.0)) return 0;
            } else if (v != F0[c * nb + r]) {
                return 0;
            }
        }
    for (int r = 0; r < m; ++r)
        for (int c = 0; c < n; ++c) nl->M0[r * n + c] = F0[r * nb + m + c];
    nl->cnt = 0;
    for (int k = 0; k < nv; ++k) {
        const double *Fk = F + (size_t)k * nn;
        int cnt = 0, pos[2] = {0, 0};
        for (int e = 0; e < nn; ++e)
            if (Fk[e] != 0.0) {
                if (cnt == 2) return 0;
                pos[cnt++] = e;
            }
        if (cnt == 0) continue;
        /* row-major order: the upper block's entry (r, c) comes before its mirror (c, r) */
        const int r = pos[0] / nb, c = pos[0] % nb;
        if (cnt != 2 || !(r < m && c >= m) || pos[1] != c * nb + r || Fk[pos[0]] != Fk[pos[1]]) return 0;
        nl->var[nl->cnt] = k;
        nl->row[nl->cnt] = r;
        nl->col[nl->cnt] = c - m;
        nl->val[nl->cnt++] = Fk[pos[0]];
    }
    nl->m = m;
    nl->n = n;
    nl->ab = a * b;
    return 1;
}

/* 1 if the LMI has the norm-bound form for some split (the smallest m is taken), nl filled; else 0. */
FCB_INLINE int fcb_norm_lmi_detect(int nb, int nv, const double *F0, const double *F, fcb_norm_lmi *nl)
{
    for (int m = 1; 2 * m <= nb; ++m)
        if (fcb_norm_lmi_split(nb, nv, m, F0, F, nl)) return 1;
    return 0;
}

/* M(x) (m×n) and the Cholesky factor L of Y = ab I − M Mᵀ (m×m); 0, or −1 outside the cone. */
FCB_INLINE int fcb_norm_lmi_factor(const fcb_norm_lmi *nl, const double *x, double *M, double *L)
{
    const int m = nl->m, n = nl->n;
    double Y[MAXB * MAXB];
    for (int e = 0; e < m * n; ++e) M[e] = nl->M0[e];
    for (int a = 0; a < nl->cnt; ++a) M[nl->row[a] * n + nl->col[a]] += x[nl->var[a]] * nl->val[a];
    for (int r = 0; r < m; ++r)
        for (int s = 0; s <= r; ++s) {
            double v = r == s ? nl->ab : 0.0;
            for (int c = 0; c < n; ++c) v -= M[r * n + c] * M[s * n + c];
            Y[r * m + s] = Y[s * m + r] = v;
        }
    return fcb_chol(m, Y, L);
}

/* The barrier's part of the gradient g and Hessian H (nv×nv) at x; 0, or −1 outside the cone. */
FCB_INLINE int fcb_norm_lmi_grad_hess(const fcb_norm_lmi *nl, int nv, const double *x, double *g, double *H)
{
    const int m = nl->m, n = nl->n;
    double M[MAXB * MAXB], L[MAXB * MAXB], G[MAXB * MAXB], V[MAXB * MAXB], U[MAXB * MAXB];
    if (fcb_norm_lmi_factor(nl, x, M, L) != 0) return -1;
    fcb_chol_inverse(m, L, G);
    for (int r = 0; r < m; ++r)
        for (int c = 0; c < n; ++c) {
            double v = 0.0;
            for (int s = 0; s < m; ++s) v += G[r * m + s] * M[s * n + c];
            V[r * n + c] = v;
        }
    for (int j = 0; j < n; ++j)
        for (int q = 0; q < n; ++q) {
            double v = j == q ? 1.0 : 0.0; /* δ_jq + (Mᵀ V)_jq */
            for (int r = 0; r < m; ++r) v += M[r * n + j] * V[r * n + q];
            U[j * n + q] = v;
        }
    for (int a = 0; a < nl->cnt; ++a) {
        const int k = nl->var[a], i = nl->row[a], j = nl->col[a];
        const double va = nl->val[a];
        g[k] += 2.0 * va * V[i * n + j];
        for (int b = a; b < nl->cnt; ++b) {
            const int l = nl->var[b], p = nl->row[b], q = nl->col[b];
            const double h = 2.0 * va * nl->val[b] * (G[p * m + i] * U[j * n + q] + V[p * n + j] * V[i * n + q]);
            H[k * nv + l] += h;
            if (b != a) H[l * nv + k] += h;
        }
    }
    return 0;
}

#endif /* FCB_NORM_LMI_H */
