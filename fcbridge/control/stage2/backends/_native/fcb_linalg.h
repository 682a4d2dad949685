/* Dense linear algebra the compiled stage-2 solvers share: Cholesky factorisations and solves, quadratic forms.
 *
 * Static inline functions (each solver's translation unit gets its own copy, so the compiler sees the
 * same code it would for a local function); matrices are dense row-major doubles, n×n.
 */

#ifndef FCB_LINALG_H
#define FCB_LINALG_H

#include <math.h>

/* A solver may define FCB_INLINE before inclusion: fcb_stage2.c forces inlining (its body instantiated for
 * the fixed-wing sizes unrolls, ≈ 5 % faster); the region solvers' larger bodies leave it to the compiler
 * (forced, their code was 2.6× larger and ≈ 10 % slower with the caches cold, as between two ticks). */
#ifndef FCB_INLINE
#define FCB_INLINE static inline
#endif

/* Cholesky A = L Lᵀ of the symmetric n×n A (lower triangle read); L lower with zeros above.
 * Returns 0 iff every pivot is positive and finite (A ≻ 0). */
FCB_INLINE int fcb_chol(int n, const double *A, double *L)
{
    for (int j = 0; j < n; ++j) {
        double s = A[j * n + j];
        for (int k = 0; k < j; ++k) s -= L[j * n + k] * L[j * n + k];
        if (!(s > 0.0) || !isfinite(s)) return -1;
        const double d = sqrt(s);
        L[j * n + j] = d;
        for (int i = j + 1; i < n; ++i) {
            double r = A[i * n + j];
            for (int k = 0; k < j; ++k) r -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = r / d;
            L[j * n + i] = 0.0;
        }
    }
    return 0;
}

/* Cholesky of the Newton matrix with tiny-pivot replacement: a pivot that rounding has driven to
 * below 1e-14 of its diagonal entry is set huge, zeroing the step along that direction instead
 * of failing (the usual safeguard for interior-point normal equations). −1 on non-finite. */
FCB_INLINE int fcb_chol_newton(int n, const double *A, double *L)
{
    for (int j = 0; j < n; ++j) {
        const double a = A[j * n + j];
        double s = a;
        for (int k = 0; k < j; ++k) s -= L[j * n + k] * L[j * n + k];
        if (!isfinite(s)) return -1;
        const double d = (s > 1e-14 * fabs(a) && s > 0.0) ? sqrt(s) : 1e64;
        L[j * n + j] = d;
        for (int i = j + 1; i < n; ++i) {
            double r = A[i * n + j];
            for (int k = 0; k < j; ++k) r -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = r / d;
            L[j * n + i] = 0.0;
        }
    }
    return 0;
}

/* Solve L Lᵀ y = b in place. */
FCB_INLINE void fcb_chol_solve(int n, const double *L, double *b)
{
    for (int i = 0; i < n; ++i) {
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= L[i * n + k] * b[k];
        b[i] = s / L[i * n + i];
    }
    for (int i = n - 1; i >= 0; --i) {
        double s = b[i];
        for (int k = i + 1; k < n; ++k) s -= L[k * n + i] * b[k];
        b[i] = s / L[i * n + i];
    }
}

#define FCB_INVERSE_MAXN 16

/* W = (L Lᵀ)⁻¹ by n solves L Lᵀ w_c = e_c. The forward solve starts at row c: above it the unknowns are 0 and
 * below it the terms of those zeros add nothing (the values fcb_chol_solve computes, without the zero work).
 * n ≤ FCB_INVERSE_MAXN. */
FCB_INLINE void fcb_chol_inverse(int n, const double *L, double *W)
{
    double e[FCB_INVERSE_MAXN];
    for (int c = 0; c < n; ++c) {
        for (int r = 0; r < c; ++r) e[r] = 0.0;
        e[c] = 1.0 / L[c * n + c];
        for (int i = c + 1; i < n; ++i) {
            double s = 0.0;
            for (int k = c; k < i; ++k) s -= L[i * n + k] * e[k];
            e[i] = s / L[i * n + i];
        }
        for (int i = n - 1; i >= 0; --i) {
            double s = e[i];
            for (int k = i + 1; k < n; ++k) s -= L[k * n + i] * e[k];
            e[i] = s / L[i * n + i];
        }
        for (int r = 0; r < n; ++r) W[r * n + c] = e[r];
    }
}

/* ½xᵀQx + qᵀx + c for the dense n×n Q. */
FCB_INLINE double fcb_quad_value(int n, const double *Q, const double *q, double c, const double *x)
{
    double f = c;
    for (int i = 0; i < n; ++i) {
        double s = 0.0;
        for (int j = 0; j < n; ++j) s += Q[i * n + j] * x[j];
        f += x[i] * (0.5 * s + q[i]);
    }
    return f;
}

/* g = t (Qx + q) and H = t Q: the gradient and Hessian of t (½xᵀQx + qᵀx). */
FCB_INLINE void fcb_quad_grad_hess(int n, const double *Q, const double *q, const double *x, double t, double *g,
                                   double *H)
{
    for (int i = 0; i < n; ++i) {
        double s = q[i];
        for (int j = 0; j < n; ++j) {
            s += Q[i * n + j] * x[j];
            H[i * n + j] = t * Q[i * n + j];
        }
        g[i] = t * s;
    }
}

/* d = −(Qx + q): minus the gradient of ½xᵀQx + qᵀx. */
FCB_INLINE void fcb_quad_descent(int n, const double *Q, const double *q, const double *x, double *d)
{
    for (int i = 0; i < n; ++i) {
        double s = q[i];
        for (int j = 0; j < n; ++j) s += Q[i * n + j] * x[j];
        d[i] = -s;
    }
}

#endif /* FCB_LINALG_H */
