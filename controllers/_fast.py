"""Compiled TPIK solver (numba): the same algorithm as :func:`controllers.solver.solve_tpik`.

The readable reference lives in :mod:`controllers.solver`; this module computes the same
``ydot`` (to rounding, ~1e-12) about 20x faster, for the control loops that run several solves
per cycle. Everything works on packed arrays (all levels' rows stacked) and a workspace that
:class:`TPIKSolver` allocates once, so a solve allocates nothing in the kernel.

Exact reformulations used (each gives the same matrix as TPIK.md section 3, not an
approximation):

- Rows with zero activation contribute nothing to ``X^T A X`` nor to ``X^T A A`` (and their
  columns of ``X^{#,A,Q}`` are zero), so each level is first compressed to its active rows.
- ``M = X^T A X`` (the ``Q = I`` inverse ``P``) is PSD of rank <= m. With ``Xs = A^{1/2} X`` and
  the regularized inverse ``f`` applied to eigenvalues (``f(0) = 0``), the push-through identity
  ``f(Xs^T Xs) Xs^T = Xs^T f(Xs Xs^T)`` gives ``P = Xs^T f(Xs Xs^T) A^{3/2}``: an m x m problem
  (m <= 5 here) instead of n x n.
- While ``Q = I`` (until the first active level) the eta term vanishes and ``W = X P``.
- ``f(s) = 1/s`` for every eigenvalue above theta (the damping is zero there), so when a
  Cholesky factorization of ``M - theta I`` succeeds (all eigenvalues > theta) ``f(M) B`` is a
  plain Cholesky solve. Otherwise a symmetric eigendecomposition of M is used (no general
  SVD): Householder tridiagonalization plus implicit Wilkinson-shift QR, written in plain
  loops (about 2 us for 8 x 8), with cyclic Jacobi as a fallback should QR not converge.
  The damping level's ``M_W = Q^T Q + eta (I-Q)^T (I-Q)`` always has
  eigenvalues >= eta / (1 + eta), so it always takes the Cholesky path for eta >~ theta.

fastmath is off so that the results follow the reference's arithmetic closely.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba as nb
import numpy as np

from controllers.solver import BUDGET_FLOOR, SINGULAR_VALUE_CUTOFF

__all__ = ["TPIKSolver", "solve_levels_fast"]

_CUTOFF = SINGULAR_VALUE_CUTOFF
_FLOOR = BUDGET_FLOOR

# kernel status codes -> what was wrong with the inputs
_STATUS = {
    1: "activation must be finite and lie in [0, 1]",
    2: "jacobian must be finite",
    3: "reference_rate must be finite",
}


@nb.njit(cache=True)
def _chol(M, k, shift, L):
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
def _chol_solve(L, k, B, c):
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
def _jacobi(A, k, w, V):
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
def _tridiag_qr(A, k, w, V, hv):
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
def _f_apply(M, k, B, c, lam, theta, L, E, V, w, T, hv):
    """B <- f(M) B in place, f the bell-regularized inverse of TPIK.md section 3 applied to the
    singular values of the symmetric PSD k x k M (B is k x c). Returns 1 if an
    eigendecomposition was needed."""
    shift = theta if theta > _CUTOFF else _CUTOFF
    if _chol(M, k, shift, L):
        # every eigenvalue > theta: no damping there, f(M) = M^{-1}
        _chol(M, k, 0.0, L)
        _chol_solve(L, k, B, c)
        return 0
    for i in range(k):
        for j in range(k):
            E[i, j] = M[i, j]
    if not _tridiag_qr(E, k, w, V, hv):
        # never seen in practice; Jacobi always converges (more slowly)
        for i in range(k):
            for j in range(k):
                E[i, j] = M[i, j]
        _jacobi(E, k, w, V)
    for i in range(k):
        s = abs(w[i])  # singular value of the symmetric M
        if s <= _CUTOFF:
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
def _level(
    X, ai, e, m, n, Q, q_identity, lam, theta, eta, G, Mn, Pt, Bn, L, E, V, w, T, hv, u, d
):
    """One level of eq. 3 on the compressed rows: fills d = Q P W e and leaves P^T in Pt
    (m x n) for the Q update. X = J_k Q (m x n), ai the (positive) activations, e = xbar - J rho.
    """
    # ---- P = Xs^T f(Xs Xs^T) A^{3/2}, Xs = A^{1/2} X (push-through, m x m problem)
    sa = u  # sqrt(a), reused as u below once P is built
    for i in range(m):
        sa[i] = math.sqrt(ai[i])
    trace = 0.0
    for i in range(m):
        for j in range(i + 1):
            t = 0.0
            for c in range(n):
                t += X[i, c] * X[j, c]
            t *= sa[i] * sa[j]
            G[i, j] = t
            G[j, i] = t
        trace += G[i, i]
    if trace <= _CUTOFF:
        # every eigenvalue of the PSD G is <= its trace <= the cut-off: f(G) = 0, so P = 0
        # and this level changes nothing (e.g. the damping level once Q has become ~0)
        for i in range(m):
            for c in range(n):
                Pt[i, c] = 0.0
        for c in range(n):
            d[c] = 0.0
        return False
    for i in range(m):  # F = f(G) A^{3/2}, built in Bn (m x m)
        for j in range(m):
            Bn[i, j] = 0.0
        Bn[i, i] = ai[i] * sa[i]
    _f_apply(G, m, Bn, m, lam, theta, L, E, V, w, T, hv)
    for i in range(m):  # Pt = (Xs^T F)^T = F^T Xs, m x n
        for c in range(n):
            Pt[i, c] = 0.0
        for r in range(m):
            f = Bn[r, i] * sa[r]
            for c in range(n):
                Pt[i, c] += f * X[r, c]
    # ---- u = W e with W = X X^{#,A,Q}
    if q_identity:
        # Q = I: the eta term vanishes and X^{#,A,Q} = P, so W e = X (P e)
        for c in range(n):
            t = 0.0
            for i in range(m):
                t += Pt[i, c] * e[i]
            d[c] = t
        for i in range(m):
            t = 0.0
            for c in range(n):
                t += X[i, c] * d[c]
            u[i] = t
    else:
        # M_W = X^T A X + eta (I - Q)^T (I - Q)
        for i in range(n):
            for j in range(i + 1):
                t = 0.0
                for r in range(m):
                    t += ai[r] * X[r, i] * X[r, j]
                s = 0.0
                for r in range(n):
                    rri = (1.0 if r == i else 0.0) - Q[r, i]
                    rrj = (1.0 if r == j else 0.0) - Q[r, j]
                    s += rri * rrj
                t += eta * s
                Mn[i, j] = t
                Mn[j, i] = t
        # only X^{#,A,Q} e is needed: b = X^T A A e (n), then f(M_W) b, then X (.)
        for c in range(n):
            t = 0.0
            for r in range(m):
                t += X[r, c] * ai[r] * ai[r] * e[r]
            Bn[c, 0] = t
        one = m // m  # 1, but not a compile-time literal: avoids a second specialization
        _f_apply(Mn, n, Bn, one, lam, theta, L, E, V, w, T, hv)
        for i in range(m):
            t = 0.0
            for c in range(n):
                t += X[i, c] * Bn[c, 0]
            u[i] = t
    # ---- d = Q (P u)
    for c in range(n):
        t = 0.0
        for i in range(m):
            t += Pt[i, c] * u[i]
        w[c] = t
    if q_identity:
        for c in range(n):
            d[c] = w[c]
    else:
        for r in range(n):
            t = 0.0
            for c in range(n):
                t += Q[r, c] * w[c]
            d[r] = t
    return True


@nb.njit(cache=True)
def _saturate(d, n, budget):
    """Sat of TPIK.md section 4: one factor for the whole vector so |d_i| <= budget_i."""
    scale = 1.0
    for i in range(n):
        mag = abs(d[i])
        if mag > budget[i]:
            f = budget[i] / mag
            if f < scale:
                scale = f
    if scale < 1.0:
        for i in range(n):
            d[i] *= scale


@nb.njit(cache=True)
def _tpik(
    a, J, xbar, offsets, lams, thetas, lam_d, theta_d, eta, damping, limits, use_limits,
    Q, X, ai, e, rows, G, Mn, Pt, Bn, L, E, V, w, T, hv, u, d, budget, rho,
):  # fmt: skip
    """The TPIK recursion (eq. 3) on packed arrays; result in rho. Returns a status code
    (0 ok, 1 bad activation, 2 non-finite Jacobian, 3 non-finite reference rate)."""
    n = J.shape[1]
    ntot = J.shape[0]
    for r in range(ntot):
        if not (a[r] >= 0.0 and a[r] <= 1.0):  # also rejects NaN
            return 1
        if not math.isfinite(xbar[r]):
            return 3
        for c in range(n):
            if not math.isfinite(J[r, c]):
                return 2
    for i in range(n):
        rho[i] = 0.0
        budget[i] = limits[i]
        for j in range(n):
            Q[i, j] = 0.0
        Q[i, i] = 1.0
    nlev = offsets.shape[0] - 1
    # Q = I until the first level that changes it; written as a runtime value (not the literal
    # True) so that numba compiles _level once, for a plain bool
    q_identity = nlev >= 0
    last = nlev + 1 if damping else nlev
    for k in range(last):
        if k < nlev:
            m = 0
            for r in range(offsets[k], offsets[k + 1]):
                if a[r] > 0.0:
                    rows[m] = r
                    m += 1
            if m == 0:
                continue  # an inactive level changes nothing
            lam = lams[k]
            theta = thetas[k]
            for i in range(m):
                r = rows[i]
                ai[i] = a[r]
                t = xbar[r]
                for c in range(n):
                    t -= J[r, c] * rho[c]
                e[i] = t
                if q_identity:
                    for c in range(n):
                        X[i, c] = J[r, c]
                else:
                    for c in range(n):
                        t = 0.0
                        for p in range(n):
                            t += J[r, p] * Q[p, c]
                        X[i, c] = t
        else:
            # damping level: J = I, A = I, xbar = 0, so X = Q and e = -rho
            m = n
            lam = lam_d
            theta = theta_d
            for i in range(n):
                ai[i] = 1.0
                e[i] = -rho[i]
                for c in range(n):
                    X[i, c] = Q[i, c]
        if not _level(
            X, ai, e, m, n, Q, q_identity, lam, theta, eta, G, Mn, Pt, Bn, L, E, V, w, T, hv, u, d
        ):
            continue  # P = 0: neither rho nor Q changes
        if use_limits:
            _saturate(d, n, budget)
            for i in range(n):
                b = budget[i] - abs(d[i])
                floor = _FLOOR * limits[i]
                budget[i] = b if b > floor else floor
        for i in range(n):
            rho[i] += d[i]
        if k < nlev:
            # Q <- Q (I - P X) = Q - (Q P) X; (Q P) goes in Bn (n x m)
            for r in range(n):
                for i in range(m):
                    t = 0.0
                    if q_identity:
                        t = Pt[i, r]
                    else:
                        for c in range(n):
                            t += Q[r, c] * Pt[i, c]
                    Bn[r, i] = t
            for r in range(n):
                for c in range(n):
                    t = 0.0
                    for i in range(m):
                        t += Bn[r, i] * X[i, c]
                    Q[r, c] -= t
            q_identity = False
    if use_limits:
        _saturate(rho, n, limits)
    return 0


def workspace_size(n: int, k: int) -> int:
    """Length of the flat float64 workspace of :func:`tpik_kernel` (k = max(n, level rows))."""
    return 2 * n * n + 2 * k * n + 6 * k * k + 5 * k + 2 * n


@nb.njit(cache=True)
def _take(buf, o, size):
    return buf[o : o + size], o + size


@nb.njit(cache=True)
def tpik_kernel(a, J, xbar, offsets, lams, thetas, params, limits, flags, fws, rows, rho):
    """Entry point with few arguments (numba's per-call dispatch cost grows with their number):
    params = [lam_d, theta_d, eta] (damping-level regularization, eta), flags =
    [damping_level, use_limits], fws a flat workspace of :func:`workspace_size` floats, rows an
    int64 workspace of k entries. Result in rho; returns the status code of :func:`_tpik`."""
    n = J.shape[1]
    k = rows.shape[0]
    o = 0
    v, o = _take(fws, o, n * n)
    Q = v.reshape((n, n))
    v, o = _take(fws, o, k * n)
    X = v.reshape((k, n))
    v, o = _take(fws, o, k * n)
    Pt = v.reshape((k, n))
    v, o = _take(fws, o, n * n)
    Mn = v.reshape((n, n))
    v, o = _take(fws, o, k * k)
    G = v.reshape((k, k))
    v, o = _take(fws, o, k * k)
    Bn = v.reshape((k, k))
    v, o = _take(fws, o, k * k)
    L = v.reshape((k, k))
    v, o = _take(fws, o, k * k)
    E = v.reshape((k, k))
    v, o = _take(fws, o, k * k)
    V = v.reshape((k, k))
    v, o = _take(fws, o, k * k)
    T = v.reshape((k, k))
    ai, o = _take(fws, o, k)
    e, o = _take(fws, o, k)
    w, o = _take(fws, o, k)
    hv, o = _take(fws, o, k)
    u, o = _take(fws, o, k)
    d, o = _take(fws, o, n)
    budget, o = _take(fws, o, n)
    return _tpik(
        a, J, xbar, offsets, lams, thetas, params[0], params[1], params[2], flags[0] != 0,
        limits, flags[1] != 0, Q, X, ai, e, rows, G, Mn, Pt, Bn, L, E, V, w, T, hv, u, d,
        budget, rho,
    )  # fmt: skip


def _positive_finite(x: float, name: str, allow_zero: bool) -> float:
    x = float(x)
    ok = math.isfinite(x) and (x >= 0.0 if allow_zero else x > 0.0)
    if not ok:
        raise ValueError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0, got {x!r}")
    return x


class TPIKSolver:
    """Reusable compiled TPIK solver for a fixed hierarchy shape (paper eq. 3, TPIK.md 3-4).

    Args:
        n: number of control variables (8 for one YouBot).
        level_sizes: rows of each level, highest priority first (e.g. ``(5, 1, 1, 3, 3, 5)``).
        lam, theta: regularization of every level without its own value, and of the damping
            level (defaults 1e-4, 1e-2).
        eta: control-direction regularization (10: MATLAB reference, 1: C++ library).
        damping_level: run the final ``(I, I, 0)`` level.
        velocity_limits: None or (n,) positive bounds: the ``Sat`` budget of TPIK.md section 4.
        level_lams, level_thetas: None or one value per level (None entries: use lam/theta),
            e.g. the manipulability level's ``1e-6`` / ``1e-4``.

    :meth:`solve` takes the stacked activations ``a`` (sum(level_sizes),), Jacobians
    ``J`` (sum(level_sizes), n) and reference rates ``xbar`` (sum(level_sizes),) and returns
    ``ydot`` (n,), equal to :func:`controllers.solve_tpik` on the same levels to ~1e-12.
    Inputs are checked (shapes in Python, finiteness and ``0 <= a <= 1`` in the kernel) and a
    violation raises ValueError. An instance owns one workspace: not thread-safe, use one
    solver per thread. The first solve in a fresh checkout compiles the kernel (~10-15 s on
    the 2-core box); numba's cache (``cache=True``) makes later processes load it in ~0.3 s.
    """

    def __init__(
        self,
        n: int,
        level_sizes: Sequence[int],
        *,
        lam: float = 1e-4,
        theta: float = 1e-2,
        eta: float = 10.0,
        damping_level: bool = True,
        velocity_limits=None,
        level_lams: Sequence[float | None] | None = None,
        level_thetas: Sequence[float | None] | None = None,
    ) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = n = int(n)
        sizes = [int(s) for s in level_sizes]
        if not sizes or any(s < 1 for s in sizes) or any(
            s != s0 for s, s0 in zip(sizes, level_sizes, strict=True)
        ):
            raise ValueError(f"level_sizes must be positive integers, got {level_sizes!r}")
        self.level_sizes = tuple(sizes)
        self.lam = _positive_finite(lam, "lam", True)
        self.theta = _positive_finite(theta, "theta", False)
        self.eta = _positive_finite(eta, "eta", True)
        self.damping_level = bool(damping_level)
        nlev = len(sizes)
        lams = [None] * nlev if level_lams is None else list(level_lams)
        thetas = [None] * nlev if level_thetas is None else list(level_thetas)
        if len(lams) != nlev or len(thetas) != nlev:
            raise ValueError(f"level_lams/level_thetas need {nlev} entries (one per level)")
        self._lams = np.array(
            [self.lam if v is None else _positive_finite(v, f"level_lams[{i}]", True)
             for i, v in enumerate(lams)], dtype=np.float64)  # fmt: skip
        self._thetas = np.array(
            [self.theta if v is None else _positive_finite(v, f"level_thetas[{i}]", False)
             for i, v in enumerate(thetas)], dtype=np.float64)  # fmt: skip
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.rows_total = int(self.offsets[-1])
        k = max(n, max(sizes))
        self._fws = np.zeros(workspace_size(n, k))
        self._rows = np.zeros(k, dtype=np.int64)
        self._params = np.array([self.lam, self.theta, self.eta])
        self._flags = np.array([int(self.damping_level), 0], dtype=np.int64)
        self.set_velocity_limits(velocity_limits)

    def set_velocity_limits(self, velocity_limits) -> None:
        """Change the saturation bounds (None: no saturation)."""
        n = self.n
        if velocity_limits is None:
            self._limits = np.ones(n)
            self._use_limits = False
            self._flags[1] = 0
            self.velocity_limits = None
            return
        lim = np.array(velocity_limits, dtype=np.float64)
        if lim.shape != (n,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0.0):
            raise ValueError(f"velocity_limits must be {n} finite values > 0, got {lim}")
        self._limits = lim
        self._use_limits = True
        self._flags[1] = 1
        self.velocity_limits = lim.copy()

    def solve(self, a, J, xbar, out: np.ndarray | None = None) -> np.ndarray:
        """ydot for stacked activations ``a`` (R,), Jacobians ``J`` (R, n) and reference rates
        ``xbar`` (R,), R = sum(level_sizes). Writes into ``out`` (n,) if given."""
        a = np.ascontiguousarray(a, dtype=np.float64)
        J = np.ascontiguousarray(J, dtype=np.float64)
        xbar = np.ascontiguousarray(xbar, dtype=np.float64)
        R = self.rows_total
        if a.shape != (R,):
            raise ValueError(f"activation must have shape ({R},), got {a.shape}")
        if J.shape != (R, self.n):
            raise ValueError(f"jacobian must have shape ({R}, {self.n}), got {J.shape}")
        if xbar.shape != (R,):
            raise ValueError(f"reference_rate must have shape ({R},), got {xbar.shape}")
        if out is None:
            out = np.empty(self.n)
        elif out.shape != (self.n,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous float64 array of shape ({self.n},)")
        status = tpik_kernel(
            a, J, xbar, self.offsets, self._lams, self._thetas, self._params, self._limits,
            self._flags, self._fws, self._rows, out,
        )  # fmt: skip
        if status:
            raise ValueError(_STATUS[status])
        return out

    def solve_prepared(self, a: np.ndarray, J: np.ndarray, xbar: np.ndarray,
                       out: np.ndarray | None = None) -> np.ndarray:
        """:meth:`solve` for callers that own preallocated stacks: contiguous float64 arrays
        of this solver's shapes (a hierarchy's ``stack``), not checked again in Python. The
        kernel still rejects non-finite values and activations outside [0, 1]."""
        if out is None:
            out = np.empty(self.n)
        status = tpik_kernel(
            a, J, xbar, self.offsets, self._lams, self._thetas, self._params, self._limits,
            self._flags, self._fws, self._rows, out,
        )  # fmt: skip
        if status:
            raise ValueError(_STATUS[status])
        return out


def solve_levels_fast(levels, lam, theta, eta, damping_level, limits) -> np.ndarray:
    """``solve_tpik(..., backend="fast")``: pack validated :class:`LevelData` and solve."""
    n = levels[0].jacobian.shape[1]
    solver = TPIKSolver(
        n,
        [lv.jacobian.shape[0] for lv in levels],
        lam=lam,
        theta=theta,
        eta=eta,
        damping_level=damping_level,
        velocity_limits=limits,
        level_lams=[lv.lam for lv in levels],
        level_thetas=[lv.theta for lv in levels],
    )
    return solver.solve(
        np.concatenate([lv.activation for lv in levels]),
        np.vstack([lv.jacobian for lv in levels]),
        np.concatenate([lv.reference_rate for lv in levels]),
    )
