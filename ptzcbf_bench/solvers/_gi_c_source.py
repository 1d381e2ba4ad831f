"""The C text of the ``gi`` kernel: :func:`ptzcbf_bench.solvers._gi_kernel.gi_range`, line for line.

:mod:`ptzcbf_bench.solvers._gi_c` compiles it with the machine's C compiler (``-ffp-contract=off``,
no fast-math: every ``a * b + c`` rounds twice, as numba's code does) and numba calls it. Each
function below is the numba piece of the same name, with the same floating-point operations in
the same order, so both kernels give the same bits (``tests/test_gi_c.py``). Arrays are
C-contiguous: ``Lt``, ``H`` (nL, nz, nz); ``q``, ``z`` (B, nz); ``A`` (B, nc, nz); ``b``, ``y``,
``ws`` (B, nc); the workspace of :func:`~ptzcbf_bench.solvers._gi_kernel.workspace` with
``n1 = nz + 1``. Python's ``max(a, b)`` (numba's too) is ``b > a ? b : a``: :c:func:`pmax`.
"""

from __future__ import annotations

__all__ = ["SOURCE", "SYMBOL"]

SYMBOL = "ptzcbf_gi_range_v1"
"""The entry point's name (bump the suffix when its arguments change)."""

SOURCE = r"""
#include <math.h>
#include <stdint.h>

enum { OPTIMAL = 0, INFEASIBLE = 1, MAX_ITER = 2, ERROR = 3 };

typedef struct {
    int64_t nz, nc, n1;
    double *G, *Q, *R, *c, *w, *yW, *v, *d, *r, *s;
    int64_t *Wi;
    uint8_t *inW;
} wk_t;

static inline double pmax(double a, double b) { return b > a ? b : a; }

/* dst = M' src (dst += with add); trans: M is Lt[li].T */
static inline void tri(int64_t nz, const double *M, int trans, const double *src, double *dst,
                       int diag, int add) {
    for (int64_t i = 0; i < nz; i++) {
        double acc = 0.0;
        int64_t j0 = diag ? i : 0, j1 = diag ? i + 1 : nz;
        for (int64_t jj = j0; jj < j1; jj++)
            acc += (trans ? M[i * nz + jj] : M[jj * nz + i]) * src[jj];
        if (add)
            dst[i] += acc;
        else
            dst[i] = acc;
    }
}

static inline void forward(int64_t k, int64_t n1, const double *R, const double *v, double *s) {
    for (int64_t jj = 0; jj < k; jj++) {
        double acc = v[jj];
        for (int64_t ll = 0; ll < jj; ll++)
            acc -= R[ll * n1 + jj] * s[ll];
        s[jj] = acc / R[jj * n1 + jj];
    }
}

static inline void backward(int64_t k, int64_t n1, const double *R, const double *v, double *r) {
    for (int64_t jj = k - 1; jj > -1; jj--) {
        double acc = v[jj];
        for (int64_t ll = jj + 1; ll < k; ll++)
            acc -= R[jj * n1 + ll] * r[ll];
        r[jj] = acc / R[jj * n1 + jj];
    }
}

static inline void qr(int64_t k, wk_t *W) {
    const int64_t nz = W->nz, n1 = W->n1;
    double *Q = W->Q, *R = W->R, *d = W->d;
    for (int64_t qj = 0; qj < k; qj++) {
        int64_t qrow = W->Wi[qj];
        for (int64_t qi = 0; qi < nz; qi++)
            d[qi] = W->G[qrow * nz + qi];
        for (int64_t ql = 0; ql < qj; ql++)
            R[ql * n1 + qj] = 0.0;
        for (int _q = 0; _q < 2; _q++) {
            for (int64_t ql = 0; ql < qj; ql++) {
                double qh = 0.0;
                for (int64_t qi = 0; qi < nz; qi++)
                    qh += Q[qi * n1 + ql] * d[qi];
                R[ql * n1 + qj] += qh;
                for (int64_t qi = 0; qi < nz; qi++)
                    d[qi] -= qh * Q[qi * n1 + ql];
            }
        }
        double qdn = 0.0;
        for (int64_t qi = 0; qi < nz; qi++)
            qdn += d[qi] * d[qi];
        qdn = sqrt(qdn);
        R[qj * n1 + qj] = qdn;
        for (int64_t qi = 0; qi < nz; qi++)
            Q[qi * n1 + qj] = d[qi] / qdn;
    }
}

static inline void row_dot(int64_t j, const wk_t *W, double *gw, double *ga) {
    double s_ = 0.0, a_ = 0.0;
    for (int64_t i = 0; i < W->nz; i++) {
        double t_ = W->G[j * W->nz + i] * W->w[i];
        s_ += t_;
        a_ += fabs(t_);
    }
    *gw = s_;
    *ga = a_;
}

static inline int bad_data(int64_t nz, int64_t nc, const double *q, const double *A, const double *b) {
    int bad = 0;
    for (int64_t i = 0; i < nz; i++)
        if (!isfinite(q[i]))
            bad = 1;
    for (int64_t j = 0; j < nc; j++) {
        if (isnan(b[j]) || b[j] == -INFINITY)
            bad = 1;
        for (int64_t i = 0; i < nz; i++)
            if (!isfinite(A[j * nz + i]))
                bad = 1;
    }
    return bad;
}

static inline void scale_member(const double *Lt, const double *q, const double *A, int diag, wk_t *W) {
    const int64_t nz = W->nz;
    tri(nz, Lt, 0, q, W->c, diag, 0);
    for (int64_t i = 0; i < nz; i++)
        W->w[i] = -W->c[i];
    for (int64_t j = 0; j < W->nc; j++) {
        W->inW[j] = 0;
        for (int64_t i = 0; i < nz; i++) {
            double acc = 0.0;
            int64_t j0 = diag ? i : 0, j1 = diag ? i + 1 : nz;
            for (int64_t jj = j0; jj < j1; jj++)
                acc += A[j * nz + jj] * Lt[jj * nz + i];
            W->G[j * nz + i] = acc;
        }
    }
}

static inline int warm_kkt(int64_t k, const double *b, wk_t *W, double eps_dep) {
    const int64_t nz = W->nz, n1 = W->n1;
    qr(k, W);
    int ok = 1;
    for (int64_t jj = 0; jj < k; jj++) {
        double gn = 0.0;
        for (int64_t i = 0; i < nz; i++)
            gn += W->G[W->Wi[jj] * nz + i] * W->G[W->Wi[jj] * nz + i];
        if (!(W->R[jj * n1 + jj] > eps_dep * sqrt(gn)))
            ok = 0;
    }
    if (!ok)
        return 0;
    for (int64_t jj = 0; jj < k; jj++)
        W->v[jj] = b[W->Wi[jj]];
    forward(k, n1, W->R, W->v, W->s);
    for (int64_t jj = 0; jj < k; jj++) {
        double acc = 0.0;
        for (int64_t i = 0; i < nz; i++)
            acc += W->Q[i * n1 + jj] * W->c[i];
        W->v[jj] = acc + W->s[jj];
    }
    backward(k, n1, W->R, W->v, W->r);
    for (int64_t jj = 0; jj < k; jj++) {
        W->yW[jj] = -W->r[jj];
        if (!(W->yW[jj] >= 0.0))
            ok = 0;
    }
    return ok;
}

static inline int64_t warm_start(const double *b, const int8_t *ws, wk_t *W, double feas_tol, double eps_dep) {
    const int64_t nz = W->nz, nc = W->nc, n1 = W->n1;
    int64_t k = 0;
    for (int64_t j = 0; j < nc; j++)
        if (ws[j] != 0 && isfinite(b[j]) && k < nz)
            W->Wi[k++] = j;
    if (k == 0)
        return 0;
    int ok = warm_kkt(k, b, W, eps_dep);
    if (ok) {
        for (int64_t i = 0; i < nz; i++) {
            double acc = -W->c[i];
            for (int64_t jj = 0; jj < k; jj++)
                acc += W->Q[i * n1 + jj] * W->v[jj];
            W->w[i] = acc;
        }
        for (int64_t jj = 0; jj < k; jj++)
            W->inW[W->Wi[jj]] = 1;
        for (int64_t j = 0; j < nc; j++) {
            if (W->inW[j] || !isfinite(b[j]))
                continue;
            double gw, ga;
            row_dot(j, W, &gw, &ga);
            if (gw - b[j] > feas_tol * (1.0 + pmax(fabs(b[j]), ga))) {
                ok = 0;
                break;
            }
        }
    }
    if (ok)
        return k;
    for (int64_t j = 0; j < nc; j++)
        W->inW[j] = 0;
    for (int64_t i = 0; i < nz; i++)
        W->w[i] = -W->c[i];
    return 0;
}

static inline double project(int64_t p, int64_t k, wk_t *W) {
    const int64_t nz = W->nz, n1 = W->n1;
    double *d = W->d, *v = W->v, *Q = W->Q;
    for (int64_t i = 0; i < nz; i++)
        d[i] = W->G[p * nz + i];
    for (int64_t jj = 0; jj < k; jj++)
        v[jj] = 0.0;
    for (int _ = 0; _ < 2; _++) {
        for (int64_t jj = 0; jj < k; jj++) {
            double h = 0.0;
            for (int64_t i = 0; i < nz; i++)
                h += Q[i * n1 + jj] * d[i];
            v[jj] += h;
            for (int64_t i = 0; i < nz; i++)
                d[i] -= h * Q[i * n1 + jj];
        }
    }
    backward(k, n1, W->R, v, W->r);
    double dn2 = 0.0;
    for (int64_t i = 0; i < nz; i++)
        dn2 += d[i] * d[i];
    return dn2;
}

static inline int64_t append_row(int64_t p, int64_t k, double yp, double dn2, wk_t *W) {
    const int64_t n1 = W->n1;
    double dn = sqrt(dn2);
    for (int64_t i = 0; i < W->nz; i++)
        W->Q[i * n1 + k] = W->d[i] / dn;
    for (int64_t jj = 0; jj < k; jj++)
        W->R[jj * n1 + k] = W->v[jj];
    W->R[k * n1 + k] = dn;
    W->Wi[k] = p;
    W->yW[k] = yp;
    W->inW[p] = 1;
    return k + 1;
}

static inline int64_t drop_row(int64_t drop, int64_t k, wk_t *W) {
    W->inW[W->Wi[drop]] = 0;
    for (int64_t jj = drop; jj < k - 1; jj++) {
        W->Wi[jj] = W->Wi[jj + 1];
        W->yW[jj] = W->yW[jj + 1];
    }
    k -= 1;
    qr(k, W);
    return k;
}

/* steps until row p is active: returns the status; *it and *k updated */
static inline int add_row(int64_t p, int64_t *k, int64_t *it, const double *b, wk_t *W, double eps_dep,
                          int64_t max_iter) {
    const int64_t nz = W->nz;
    double yp = 0.0, gn2 = 0.0;
    for (int64_t i = 0; i < nz; i++)
        gn2 += W->G[p * nz + i] * W->G[p * nz + i];
    for (;;) {
        *it += 1;
        if (*it > max_iter)
            return MAX_ITER;
        double dn2 = project(p, *k, W);
        double t2 = INFINITY;
        if (dn2 > eps_dep * eps_dep * gn2 && gn2 > 0.0) {
            double num = -b[p], den = 0.0;
            for (int64_t i = 0; i < nz; i++) {
                num += W->G[p * nz + i] * W->w[i];
                den += W->G[p * nz + i] * W->d[i];
            }
            t2 = pmax(num, 0.0) / den;
        }
        double t1 = INFINITY;
        int64_t drop = -1;
        for (int64_t jj = 0; jj < *k; jj++) {
            if (W->r[jj] > 0.0) {
                double ratio = W->yW[jj] / W->r[jj];
                if (ratio < t1) {
                    t1 = ratio;
                    drop = jj;
                }
            }
        }
        if (t1 == INFINITY && t2 == INFINITY)
            return INFEASIBLE;
        int full = t2 <= t1;
        double t = full ? t2 : t1;
        if (t2 != INFINITY)
            for (int64_t i = 0; i < nz; i++)
                W->w[i] -= t * W->d[i];
        for (int64_t jj = 0; jj < *k; jj++) {
            W->yW[jj] -= t * W->r[jj];
            if (W->yW[jj] < 0.0)
                W->yW[jj] = 0.0;
        }
        yp += t;
        if (full) {
            *k = append_row(p, *k, yp, dn2, W);
            return OPTIMAL;
        }
        *k = drop_row(drop, *k, W);
    }
}

static inline int cold_start(const double *b, wk_t *W, double feas_tol, double eps_dep, int64_t max_iter,
                             int64_t *it, int64_t *k) {
    *k = 0;
    *it = 0;
    for (;;) {
        double best = feas_tol;
        int64_t p = -1;
        for (int64_t j = 0; j < W->nc; j++) {
            if (W->inW[j] || !isfinite(b[j]))
                continue;
            double gw, ga;
            row_dot(j, W, &gw, &ga);
            double viol = gw - b[j];
            if (viol > 0.0) {
                double sc = viol / (1.0 + pmax(fabs(b[j]), ga));
                if (sc > best) {
                    best = sc;
                    p = j;
                }
            }
        }
        if (p < 0)
            return OPTIMAL;
        int st = add_row(p, k, it, b, W, eps_dep, max_iter);
        if (st != OPTIMAL)
            return st;
    }
}

static inline void refine_step(int64_t k, const double *Lt, const double *H, const double *q, const double *A,
                               const double *b, double *z, int diag, wk_t *W) {
    const int64_t nz = W->nz, n1 = W->n1;
    for (int64_t i = 0; i < nz; i++) {
        double acc = q[i];
        int64_t j0 = diag ? i : 0, j1 = diag ? i + 1 : nz;
        for (int64_t jj = j0; jj < j1; jj++)
            acc += H[i * nz + jj] * z[jj];
        for (int64_t jj = 0; jj < k; jj++)
            acc += A[W->Wi[jj] * nz + i] * W->yW[jj];
        W->d[i] = -acc;
    }
    tri(nz, Lt, 0, W->d, W->c, diag, 0);
    for (int64_t jj = 0; jj < k; jj++) {
        double acc = b[W->Wi[jj]];
        for (int64_t i = 0; i < nz; i++)
            acc -= A[W->Wi[jj] * nz + i] * z[i];
        W->v[jj] = acc;
    }
    forward(k, n1, W->R, W->v, W->s);
    for (int64_t jj = 0; jj < k; jj++) {
        double acc = 0.0;
        for (int64_t i = 0; i < nz; i++)
            acc += W->Q[i * n1 + jj] * W->c[i];
        W->v[jj] = acc - W->s[jj];
    }
    backward(k, n1, W->R, W->v, W->r);
    for (int64_t i = 0; i < nz; i++)
        W->w[i] = W->c[i];
    for (int64_t jj = 0; jj < k; jj++) {
        double h = W->v[jj];
        for (int64_t i = 0; i < nz; i++)
            W->w[i] -= W->Q[i * n1 + jj] * h;
    }
    tri(nz, Lt, 1, W->w, z, diag, 1);
    for (int64_t jj = 0; jj < k; jj++)
        W->yW[jj] = pmax(W->yW[jj] + W->r[jj], 0.0);
}

void ptzcbf_gi_range_v1(int64_t lo, int64_t hi, int64_t nz, int64_t nc, int64_t nL,
                        const double *Lt, const double *H, const double *q, const double *A, const double *b,
                        double *z, double *y, int8_t *status, int32_t *iters, int8_t *ws,
                        double *G, double *Q, double *R, int64_t *Wi, uint8_t *inW, double *c, double *w,
                        double *yW, double *v, double *d, double *r, double *s,
                        double feas_tol, double eps_dep, int64_t max_iter, int64_t refine, int64_t diag,
                        int64_t warm) {
    wk_t W = {nz, nc, nz + 1, G, Q, R, c, w, yW, v, d, r, s, Wi, inW};
    for (int64_t bi = lo; bi < hi; bi++) {
        int64_t li = nL == 1 ? 0 : bi;
        const double *Lb = Lt + li * nz * nz, *Hb = H + li * nz * nz;
        const double *qb = q + bi * nz, *Ab = A + bi * nc * nz, *bb = b + bi * nc;
        double *zb = z + bi * nz, *yb = y + bi * nc;
        int8_t *wsb = ws + bi * nc;
        status[bi] = ERROR;
        iters[bi] = 0;
        for (int64_t i = 0; i < nz; i++)
            zb[i] = NAN;
        for (int64_t j = 0; j < nc; j++)
            yb[j] = NAN;
        if (bad_data(nz, nc, qb, Ab, bb))
            continue;
        scale_member(Lb, qb, Ab, (int)diag, &W);
        int64_t k = warm ? warm_start(bb, wsb, &W, feas_tol, eps_dep) : 0;
        int st = OPTIMAL;
        int64_t it = 0;
        if (k == 0)
            st = cold_start(bb, &W, feas_tol, eps_dep, max_iter, &it, &k);
        status[bi] = (int8_t)st;
        iters[bi] = (int32_t)it;
        if (st != OPTIMAL)
            continue;
        tri(nz, Lb, 1, W.w, zb, (int)diag, 0);
        for (int64_t rr = 0; rr < refine; rr++) {
            if (k == 0)
                break;
            refine_step(k, Lb, Hb, qb, Ab, bb, zb, (int)diag, &W);
        }
        for (int64_t j = 0; j < nc; j++) {
            yb[j] = 0.0;
            wsb[j] = 0;
        }
        for (int64_t jj = 0; jj < k; jj++) {
            yb[Wi[jj]] = W.yW[jj];
            wsb[Wi[jj]] = 1;
        }
    }
}
"""
"""The kernel: ``ptzcbf_gi_range_v1`` (:data:`SYMBOL`), the arguments of the numba ``gi_range``
unpacked (shapes, data pointers, options)."""
