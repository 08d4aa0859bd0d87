"""The compiled TPIK recursion (paper eq. 3; ``docs/tpik.md`` section 4) on packed arrays.

Exact reformulations used (each gives the same matrix as the numpy reference,
:mod:`controllers.tpik.reference`, not an approximation):

- Rows with zero activation contribute nothing to ``X^T A X`` nor to ``X^T A A`` (and their
  columns of ``X^{#,A,Q}`` are zero), so each level is first compressed to its active rows.
- ``M = X^T A X`` (the ``Q = I`` inverse ``P``) is PSD of rank <= m. With ``Xs = A^{1/2} X`` and
  the regularized inverse ``f`` applied to eigenvalues (``f(0) = 0``), the push-through identity
  ``f(Xs^T Xs) Xs^T = Xs^T f(Xs Xs^T)`` gives ``P = Xs^T f(Xs Xs^T) A^{3/2}``: an m x m problem
  instead of n x n.
- While ``Q = I`` (until the first active level) the eta term vanishes and ``W = X P``.
- ``f(s) = 1/s`` for every eigenvalue above theta (the damping is zero there), so when a
  Cholesky factorization of ``M - theta I`` succeeds ``f(M) B`` is a plain Cholesky solve;
  otherwise a symmetric eigendecomposition is used (:mod:`.linalg`).
"""

from __future__ import annotations

import math

import numba as nb

from controllers._linalg import SINGULAR_VALUE_CUTOFF, f_apply

#: the velocity budget never shrinks below this fraction of the original bound (Sat)
BUDGET_FLOOR = 0.1

#: kernel status codes -> what was wrong with the inputs
STATUS = {
    1: "activation must be finite and lie in [0, 1]",
    2: "jacobian must be finite",
    3: "reference_rate must be finite",
}

@nb.njit(cache=True)
def _level(
    X, ai, e, m, n, Q, q_identity, lam, theta, eta, weighted, D, G, Mn, Pt, Bn, L, E, V, w, T,
    hv, u, d,
):  # fmt: skip
    """One level of eq. 3 on the compressed rows: fills d = Q P W e and leaves P^T in Pt
    (m x n) for the Q update. X = J_k Q (m x n), ai the (positive) activations, e = xbar - J rho.
    ``weighted``: the control-direction term uses D (the higher levels' weighted shares of
    I - Q) instead of I - Q.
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
    if trace <= SINGULAR_VALUE_CUTOFF:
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
    f_apply(G, m, Bn, m, lam, theta, L, E, V, w, T, hv)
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
        # M_W = X^T A X + eta (I - Q)^T (I - Q)   (weighted: eta D^T D)
        for i in range(n):
            for j in range(i + 1):
                t = 0.0
                for r in range(m):
                    t += ai[r] * X[r, i] * X[r, j]
                s = 0.0
                if weighted:
                    for r in range(n):
                        s += D[r, i] * D[r, j]
                else:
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
        f_apply(Mn, n, Bn, one, lam, theta, L, E, V, w, T, hv)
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
    """Sat of docs/tpik.md section 4: one factor for the whole vector so |d_i| <= budget_i."""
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
    a, J, xbar, offsets, lams, thetas, etaw, lam_d, theta_d, eta, damping, limits, use_limits,
    weighted, Q, D, X, ai, e, rows, G, Mn, Pt, Bn, L, E, V, w, T, hv, u, d, budget, rho,
):  # fmt: skip
    """The TPIK recursion (eq. 3) on packed arrays; result in rho. Returns a status code
    (0 ok, 1 bad activation, 2 non-finite Jacobian, 3 non-finite reference rate).
    ``weighted``: the control-direction term of every level uses ``D = sum_j etaw_j (Q_{j-1} -
    Q_j)`` over the levels above it (``etaw`` one weight per level) instead of ``I - Q``, which
    is that sum with every weight 1 (docs/tpik.md section 3)."""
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
            D[i, j] = 0.0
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
            X, ai, e, m, n, Q, q_identity, lam, theta, eta, weighted, D, G, Mn, Pt, Bn, L, E, V,
            w, T, hv, u, d,
        ):  # fmt: skip
            continue  # P = 0: neither rho nor Q changes
        if use_limits:
            _saturate(d, n, budget)
            for i in range(n):
                b = budget[i] - abs(d[i])
                floor = BUDGET_FLOOR * limits[i]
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
            wk = etaw[k]
            for r in range(n):
                for c in range(n):
                    t = 0.0
                    for i in range(m):
                        t += Bn[r, i] * X[i, c]
                    Q[r, c] -= t
                    if weighted:
                        D[r, c] += wk * t  # this level's share of I - Q, weighted
            q_identity = False
    if use_limits:
        _saturate(rho, n, limits)
    return 0


def workspace_size(n: int, k: int) -> int:
    """Length of the flat float64 workspace of :func:`tpik_kernel` (k = max(n, level rows))."""
    return 3 * n * n + 2 * k * n + 6 * k * k + 5 * k + 2 * n


@nb.njit(cache=True)
def _take(buf, o, size):
    return buf[o : o + size], o + size


@nb.njit(cache=True)
def tpik_kernel(a, J, xbar, offsets, lams, thetas, etaw, params, limits, flags, fws, rows, rho):
    """Entry point with few arguments (numba's per-call dispatch cost grows with their number):
    etaw the levels' control-direction weights, params = [lam_d, theta_d, eta] (damping-level
    regularization, eta), flags = [damping_level, use_limits, weighted], fws a flat workspace of
    :func:`workspace_size` floats, rows an int64 workspace of k entries. Result in rho; returns
    the status code of :func:`_tpik`."""
    n = J.shape[1]
    k = rows.shape[0]
    o = 0
    v, o = _take(fws, o, n * n)
    Q = v.reshape((n, n))
    v, o = _take(fws, o, n * n)
    D = v.reshape((n, n))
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
        a, J, xbar, offsets, lams, thetas, etaw, params[0], params[1], params[2], flags[0] != 0,
        limits, flags[1] != 0, flags[2] != 0, Q, D, X, ai, e, rows, G, Mn, Pt, Bn, L, E, V, w,
        T, hv, u, d, budget, rho,
    )  # fmt: skip

