"""Compiled dense linear algebra shared by the controllers' kernels (numba, plain loops, no
BLAS): the TPIK recursion (:mod:`controllers.tpik`) and the cooperation's certificates
(:mod:`controllers.cooperation`).

Small symmetric problems only (k <= 8 here): a Cholesky factorization with a shift (the
certificate that every eigenvalue exceeds the shift), its triangular solves, a symmetric
eigendecomposition (Householder tridiagonalization + implicit Wilkinson-shift QR, with cyclic
Jacobi as the fallback), and the bell-regularized inverse ``f(M) B`` of the damped
pseudo-inverse (``docs/tpik.md``, section 3). fastmath is off so that the results follow the
numpy reference's arithmetic closely.
"""

from __future__ import annotations

import math

import numba as nb

#: singular values of M at or below this count as zero (their s+ is 0)
SINGULAR_VALUE_CUTOFF = 1e-8

@nb.njit(cache=True)
def chol(M, k, shift, L):
    """L L^T = M - shift I (lower L, k x k). False if a pivot is not positive."""
    for j in range(k):
        s = M[j, j] - shift
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, k):
            t = M[i, j]
            for p in range(j):
                t -= L[i, p] * L[j, p]
            L[i, j] = t / d
    return True


@nb.njit(cache=True)
def chol_solve(L, k, B, c):
    """B <- (L L^T)^{-1} B in place (B is k x c)."""
    for col in range(c):
        for i in range(k):  # forward: L y = b
            t = B[i, col]
            for p in range(i):
                t -= L[i, p] * B[p, col]
            B[i, col] = t / L[i, i]
        for i in range(k - 1, -1, -1):  # backward: L^T x = y
            t = B[i, col]
            for p in range(i + 1, k):
                t -= L[p, i] * B[p, col]
            B[i, col] = t / L[i, i]


@nb.njit(cache=True)
def jacobi(A, k, w, V):
    """Cyclic Jacobi eigendecomposition of the symmetric k x k A (destroyed):
    A_in = V diag(w) V^T."""
    for i in range(k):
        for j in range(k):
            V[i, j] = 0.0
        V[i, i] = 1.0
    for _sweep in range(60):
        off = 0.0
        dia = 0.0
        for p in range(k):
            dia += A[p, p] * A[p, p]
            for q in range(p + 1, k):
                off += A[p, q] * A[p, q]
        if off <= 1e-32 * dia or off == 0.0:
            break
        for p in range(k - 1):
            for q in range(p + 1, k):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                app = A[p, p]
                aqq = A[q, q]
                # an element already below rounding of both diagonals is dropped: rotating
                # it would change nothing representable
                if abs(apq) < 1e-18 * abs(app) and abs(apq) < 1e-18 * abs(aqq):
                    A[p, q] = 0.0
                    A[q, p] = 0.0
                    continue
                th = (aqq - app) / (2.0 * apq)
                t = 1.0 / (abs(th) + math.sqrt(th * th + 1.0))
                if th < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                A[p, p] = app - t * apq
                A[q, q] = aqq + t * apq
                A[p, q] = 0.0
                A[q, p] = 0.0
                for r in range(k):
                    if r != p and r != q:
                        arp = A[r, p]
                        arq = A[r, q]
                        A[r, p] = c * arp - s * arq
                        A[p, r] = A[r, p]
                        A[r, q] = s * arp + c * arq
                        A[q, r] = A[r, q]
                for r in range(k):
                    vrp = V[r, p]
                    vrq = V[r, q]
                    V[r, p] = c * vrp - s * vrq
                    V[r, q] = s * vrp + c * vrq
    for i in range(k):
        w[i] = A[i, i]


@nb.njit(cache=True)
def tridiag_qr(A, k, w, V, hv):
    """Symmetric eigendecomposition A_in = V diag(w) V^T of the k x k A (destroyed):
    Householder reduction to tridiagonal form, then implicit QR steps with the Wilkinson shift
    (Golub & Van Loan, Algorithms 8.3.1 and 8.3.3). Returns False if it did not converge."""
    for i in range(k):
        for j in range(k):
            V[i, j] = 0.0
        V[i, i] = 1.0
    anorm = 0.0
    for i in range(k):
        for j in range(k):
            anorm = max(anorm, abs(A[i, j]))
    # ---- A <- H A H column by column, V <- V H
    for j in range(k - 2):
        below = 0.0
        for i in range(j + 2, k):
            below += A[i, j] * A[i, j]
        if below == 0.0:
            continue  # this column is already tridiagonal
        x0 = A[j + 1, j]
        nrm = math.sqrt(x0 * x0 + below)
        alpha = -nrm if x0 >= 0.0 else nrm  # sign chosen against cancellation in v[0]
        hv[j + 1] = x0 - alpha
        for i in range(j + 2, k):
            hv[i] = A[i, j]
        tau = 2.0 / (hv[j + 1] * hv[j + 1] + below)
        # p = tau S v, q = p - (tau/2)(p.v) v, S <- S - v q^T - q v^T (S = A[j+1:, j+1:])
        pv = 0.0
        for i in range(j + 1, k):
            t = 0.0
            for c in range(j + 1, k):
                t += A[i, c] * hv[c]
            w[i] = tau * t
            pv += w[i] * hv[i]
        kq = 0.5 * tau * pv
        for i in range(j + 1, k):
            w[i] -= kq * hv[i]
        for i in range(j + 1, k):
            for c in range(j + 1, k):
                A[i, c] -= hv[i] * w[c] + w[i] * hv[c]
        A[j + 1, j] = alpha
        A[j, j + 1] = alpha
        for i in range(j + 2, k):
            A[i, j] = 0.0
            A[j, i] = 0.0
        for r in range(k):
            t = 0.0
            for c in range(j + 1, k):
                t += V[r, c] * hv[c]
            t *= tau
            for c in range(j + 1, k):
                V[r, c] -= t * hv[c]
    # ---- implicit symmetric QR on the tridiagonal A (kept dense, band updated)
    eps = 2.220446049250313e-16
    floor = 1e-20 * anorm
    hi = k - 1
    steps = 0
    while hi > 0:
        if abs(A[hi, hi - 1]) <= eps * (abs(A[hi - 1, hi - 1]) + abs(A[hi, hi])) or abs(
            A[hi, hi - 1]
        ) <= floor:
            A[hi, hi - 1] = 0.0
            A[hi - 1, hi] = 0.0
            hi -= 1
            continue
        lo = hi - 1
        while lo > 0:
            sub = abs(A[lo, lo - 1])
            if sub <= eps * (abs(A[lo - 1, lo - 1]) + abs(A[lo, lo])) or sub <= floor:
                A[lo, lo - 1] = 0.0
                A[lo - 1, lo] = 0.0
                break
            lo -= 1
        steps += 1
        if steps > 30 * k:
            return False
        dd = 0.5 * (A[hi - 1, hi - 1] - A[hi, hi])
        b = A[hi, hi - 1]
        hyp = math.sqrt(dd * dd + b * b)
        mu = A[hi, hi] - b * b / (dd + (hyp if dd >= 0.0 else -hyp))
        x = A[lo, lo] - mu
        z = A[lo + 1, lo]
        for kk in range(lo, hi):
            r = math.sqrt(x * x + z * z)
            if r == 0.0:
                c = 1.0
                s = 0.0
            else:
                c = x / r
                s = z / r
            j0 = kk - 1 if kk - 1 > lo else lo
            j1 = kk + 2 if kk + 2 < hi else hi
            for j in range(j0, j1 + 1):  # rows kk, kk+1
                t1 = A[kk, j]
                t2 = A[kk + 1, j]
                A[kk, j] = c * t1 + s * t2
                A[kk + 1, j] = -s * t1 + c * t2
            for j in range(j0, j1 + 1):  # columns kk, kk+1
                t1 = A[j, kk]
                t2 = A[j, kk + 1]
                A[j, kk] = c * t1 + s * t2
                A[j, kk + 1] = -s * t1 + c * t2
            if kk > lo:
                A[kk + 1, kk - 1] = 0.0  # the bulge just chased
                A[kk - 1, kk + 1] = 0.0
            for rr in range(k):
                t1 = V[rr, kk]
                t2 = V[rr, kk + 1]
                V[rr, kk] = c * t1 + s * t2
                V[rr, kk + 1] = -s * t1 + c * t2
            if kk < hi - 1:
                x = A[kk + 1, kk]
                z = A[kk + 2, kk]
    for i in range(k):
        w[i] = A[i, i]
    return True


@nb.njit(cache=True)
def f_apply(M, k, B, c, lam, theta, L, E, V, w, T, hv):
    """B <- f(M) B in place, f the bell-regularized inverse of docs/tpik.md section 3 applied to the
    singular values of the symmetric PSD k x k M (B is k x c). Returns 1 if an
    eigendecomposition was needed."""
    shift = theta if theta > SINGULAR_VALUE_CUTOFF else SINGULAR_VALUE_CUTOFF
    if chol(M, k, shift, L):
        # every eigenvalue > theta: no damping there, f(M) = M^{-1}
        chol(M, k, 0.0, L)
        chol_solve(L, k, B, c)
        return 0
    sym_eig(M, k, w, V, E, hv)
    for i in range(k):
        s = abs(w[i])  # singular value of the symmetric M
        if s <= SINGULAR_VALUE_CUTOFF:
            w[i] = 0.0
            continue
        p = 0.0
        if s <= theta:
            p = lam * 0.5 * (1.0 + math.cos(math.pi * s / theta))
        sp = s / (s * s + p)
        w[i] = sp if w[i] > 0.0 else -sp  # M+ = V diag(s+) U^T, U = V sign(w)
    # B <- V diag(w) V^T B
    for i in range(k):
        for col in range(c):
            t = 0.0
            for r in range(k):
                t += V[r, i] * B[r, col]
            T[i, col] = t * w[i]
    for r in range(k):
        for col in range(c):
            t = 0.0
            for i in range(k):
                t += V[r, i] * T[i, col]
            B[r, col] = t
    return 1


@nb.njit(cache=True)
def sym_eig(A, k, w, V, T, hv):
    """``A = V diag(w) V^T`` of the symmetric k x k ``A`` (kept; ``T`` k x k and ``hv`` (k,) are
    workspace): :func:`tridiag_qr` on a copy, :func:`jacobi` on a fresh one if the QR steps do
    not converge (never seen in practice; Jacobi always converges, more slowly)."""
    for i in range(k):
        for j in range(k):
            T[i, j] = A[i, j]
    if not tridiag_qr(T, k, w, V, hv):
        for i in range(k):
            for j in range(k):
                T[i, j] = A[i, j]
        jacobi(T, k, w, V)


@nb.njit(cache=True)
def gram(A, G):
    """``G = A A^T`` (both triangles) for the m x n ``A``; returns ``trace(G)``."""
    m, n = A.shape
    tr = 0.0
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * A[j, k]
            G[i, j] = acc
            G[j, i] = acc
        tr += G[i, i]
    return tr


@nb.njit(cache=True)
def all_finite(a):
    """True when every entry of the (any-dimensional) array is finite: one compiled pass
    instead of ``np.isfinite(a).all()`` (two numpy calls and a temporary)."""
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@nb.njit(cache=True)
def any_nonzero(a):
    """True when some entry of the array is not 0."""
    for v in a.flat:
        if v != 0.0:
            return True
    return False
