"""Fused numba kernel: Algorithms 1 and 2 on the paper's LQG with nested polynomial models.

It does, per trial and per iteration, exactly what the generic path does with
``LQGTask.rollout -> discounted_returns -> weighted_mle -> criteria``, but in one pass and
without temporaries, so that figure-scale runs (10^8 env steps) take seconds. The tests check
it against the generic path.

Nested polynomial models share one weighted Gram matrix: the order-k design is the leading
block of the order-K one, whose entries are the Hankel moments ``M_p = sum_i w_i x_i^p``, and
the weighted residual sum of squares is ``S_uu - theta^T b`` at the solution, so every
candidate's weighted log-likelihood follows from 3K+2 sums.

Each chain is independent and consumes only its trial's noise, so results do not depend on
chunking or on the number of threads (``prange`` over trials).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# what a sample with negative weights does: 0 stop, 1 solve while the Gram is positive
# definite (a maximum of the weighted likelihood), 2 solve eq. 7 whenever it has a root
NEG_STOP, NEG_ALLOW, NEG_SOLVE = 0, 1, 2

# criterion codes (the chain is driven by the candidate that maximises it)
CRIT_FIXED = 0  # a single candidate: Algorithm 1
CRIT_IC_RAW = 1  # eq. 12 with raw Q weights
CRIT_IC_NORM = 2  # eq. 12 with w = n Q / sum Q
CRIT_WLL = 3  # the weighted log-likelihood (same ranking raw or normalised on one sample)

_LOG_2PI = math.log(2.0 * math.pi)
PIVOT_TOL = 1e-12  # relative Cholesky pivot of the unit-diagonal Gram: cond ~> 1e12 is singular


@numba.njit(cache=True, nogil=True)
def _solve_order(M, b, k, theta_out):
    """Solve the scaled (k+1)x(k+1) Hankel system; return min relative pivot (<=0: singular)."""
    p = k + 1
    d = np.empty(p)
    for a in range(p):
        if not M[2 * a] > 0.0:
            return -1.0
        d[a] = math.sqrt(M[2 * a])
    L = np.zeros((p, p))
    minpiv = 1.0
    for i in range(p):
        for j in range(i + 1):
            s = M[i + j] / (d[i] * d[j])
            for q in range(j):
                s -= L[i, q] * L[j, q]
            if i == j:
                if not s > PIVOT_TOL:
                    return -1.0
                if s < minpiv:
                    minpiv = s
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    y = np.empty(p)
    for i in range(p):
        s = b[i] / d[i]
        for q in range(i):
            s -= L[i, q] * y[q]
        y[i] = s / L[i, i]
    for i in range(p - 1, -1, -1):
        s = y[i]
        for q in range(i + 1, p):
            s -= L[q, i] * y[q]
        y[i] = s / L[i, i]
    for i in range(p):
        theta_out[i] = y[i] / d[i]
    return minpiv


@numba.njit(cache=True, nogil=True)
def _solve_order_lu(M, b, k, theta_out):
    """Root of the (k+1)x(k+1) system whatever the sign of the weights (partial pivoting on the
    matrix scaled by sqrt|diag|); return the smallest |pivot| relative to the largest (<=0:
    singular)."""
    p = k + 1
    d = np.empty(p)
    for a in range(p):
        v = abs(M[2 * a])
        if not v > 0.0:
            return -1.0
        d[a] = math.sqrt(v)
    A = np.empty((p, p))
    y = np.empty(p)
    for i in range(p):
        y[i] = b[i] / d[i]
        for j in range(p):
            A[i, j] = M[i + j] / (d[i] * d[j])
    minpiv = np.inf
    maxpiv = 0.0
    for col in range(p):
        piv = col
        for r in range(col + 1, p):
            if abs(A[r, col]) > abs(A[piv, col]):
                piv = r
        if piv != col:
            for j in range(p):
                tmp = A[col, j]
                A[col, j] = A[piv, j]
                A[piv, j] = tmp
            tmp = y[col]
            y[col] = y[piv]
            y[piv] = tmp
        a = abs(A[col, col])
        if a < minpiv:
            minpiv = a
        if a > maxpiv:
            maxpiv = a
        if not a > 0.0:
            return -1.0
        for r in range(col + 1, p):
            f = A[r, col] / A[col, col]
            for j in range(col, p):
                A[r, j] -= f * A[col, j]
            y[r] -= f * y[col]
    rel = minpiv / maxpiv
    if not rel > PIVOT_TOL:
        return -1.0
    for i in range(p - 1, -1, -1):
        s = y[i]
        for j in range(i + 1, p):
            s -= A[i, j] * y[j]
        y[i] = s / A[i, i]
    for i in range(p):
        theta_out[i] = y[i] / d[i]
    return rel


@numba.njit(cache=True, nogil=True)
def _run_trial(
    z, theta0, cand, crit, n, beta, c, sigma_u, sigma_w, init_mean, init_sd, carry,
    reset_bound, action_bound, div_bound, neg_mode, ln_n,
    theta_hist, chosen, wll, qsum, rmean, qmin, nreset, nfail, status, stop_iter,
):
    n_chains = theta0.shape[0]
    P = theta0.shape[1]
    K = P - 1
    n_iter = z.shape[0]
    sigma2 = sigma_u * sigma_u
    X = np.empty(n)
    U = np.empty(n)
    R = np.empty(n)
    M = np.empty(2 * K + 1)
    bb = np.empty(K + 1)
    th = np.empty(P)
    cur = np.empty(P)
    best = np.empty(P)
    for ch in range(n_chains):
        for j in range(P):
            cur[j] = theta0[ch, j]
            theta_hist[ch, 0, j] = cur[j]
        order = K
        while order > 0 and cur[order] == 0.0:
            order -= 1
        x_carry = 0.0
        for t in range(n_iter):
            zt = z[t]
            if carry and t > 0:
                x = x_carry
            else:
                x = init_mean + init_sd * zt[0]
            resets = 0
            bad = False
            rs = 0.0
            for i in range(n):
                mu = cur[order]
                for j in range(order - 1, -1, -1):
                    mu = mu * x + cur[j]
                u = mu + sigma_u * zt[1 + i]
                X[i] = x
                U[i] = u
                ua = u  # the applied action (saturated when an action bound is set)
                if action_bound > 0.0:
                    if ua > action_bound:
                        ua = action_bound
                    elif ua < -action_bound:
                        ua = -action_bound
                r = c - x * x - ua * ua
                R[i] = r
                rs += r
                zw = zt[1 + n + i]
                xn = x + ua + sigma_w * zw
                if reset_bound > 0.0 and abs(xn) > reset_bound:
                    xn = zw
                    resets += 1
                if not abs(xn) <= div_bound:
                    bad = True
                    break
                x = xn
            if bad:
                status[ch] = 1
                stop_iter[ch] = t
                break
            x_carry = x
            # Q_i = r_i + beta Q_{i+1}, reusing R in place
            q = 0.0
            qm = np.inf
            for i in range(n - 1, -1, -1):
                q = R[i] + beta * q
                R[i] = q
                if q < qm:
                    qm = q
            nreset[ch, t] = resets
            rmean[ch, t] = rs / n
            qmin[ch, t] = qm
            if not (qm >= 0.0 or neg_mode > 0):
                status[ch] = 2
                stop_iter[ch] = t
                break
            for p in range(2 * K + 1):
                M[p] = 0.0
            for p in range(K + 1):
                bb[p] = 0.0
            suu = 0.0
            for i in range(n):
                w = R[i]
                xi = X[i]
                wu = w * U[i]
                suu += wu * U[i]
                xp = 1.0
                for p in range(K + 1):
                    M[p] += w * xp
                    bb[p] += wu * xp
                    xp *= xi
                for p in range(K + 1, 2 * K + 1):
                    M[p] += w * xp
                    xp *= xi
            qs = M[0]
            qsum[ch, t] = qs
            if not qs > 0.0:
                status[ch] = 2
                stop_iter[ch] = t
                break
            best_score = -np.inf
            best_k = -1
            for k in range(K + 1):
                if not cand[ch, k]:
                    continue
                if neg_mode == 2 and qm < 0.0:
                    piv = _solve_order_lu(M, bb, k, th)
                else:
                    piv = _solve_order(M, bb, k, th)
                if piv <= 0.0:
                    # no maximiser of this candidate's weighted likelihood on this sample: it
                    # cannot be selected this iteration
                    nfail[ch, t] += 1
                    continue
                rss = suu
                for j in range(k + 1):
                    rss -= th[j] * bb[j]
                if rss < 0.0:
                    rss = 0.0
                ll = -0.5 * (qs * (_LOG_2PI + math.log(sigma2)) + rss / sigma2)
                wll[ch, t, k] = ll
                m = k + 1
                if crit[ch] == CRIT_IC_RAW:
                    score = ll - 0.5 * m * ln_n
                elif crit[ch] == CRIT_IC_NORM:
                    score = ll * (n / qs) - 0.5 * m * ln_n
                else:
                    score = ll
                if score > best_score:
                    best_score = score
                    best_k = k
                    for j in range(P):
                        best[j] = th[j] if j <= k else 0.0
            if best_k < 0:
                # with negative weights a singular Gram means the weighted likelihood is unbounded
                status[ch] = 2 if qm < 0.0 else 3
                stop_iter[ch] = t
                break
            chosen[ch, t] = best_k
            order = best_k
            for j in range(P):
                cur[j] = best[j]
                theta_hist[ch, t + 1, j] = cur[j]
        if status[ch] != 0:
            # freeze the history at the last valid parameters
            for tt in range(stop_iter[ch] + 1, n_iter + 1):
                for j in range(P):
                    theta_hist[ch, tt, j] = cur[j]


@numba.njit(cache=True, nogil=True, parallel=True)
def run_chunk(
    z, theta0, cand, crit, n, beta, c, sigma_u, sigma_w, init_mean, init_sd, carry,
    reset_bound, action_bound, div_bound, neg_mode,
    theta_hist, chosen, wll, qsum, rmean, qmin, nreset, nfail, status, stop_iter,
):
    """Run every chain of every trial in the chunk.

    z: (T, I, 2n+1) noise; theta0: (C, K+1) start of each chain; cand: (C, K+1) bool candidate
    orders of each chain; crit: (C,) criterion codes. Outputs lead with the trial axis T.
    """
    ln_n = math.log(n)
    for b in numba.prange(z.shape[0]):
        _run_trial(
            z[b], theta0, cand, crit, n, beta, c, sigma_u, sigma_w, init_mean, init_sd, carry,
            reset_bound, action_bound, div_bound, neg_mode, ln_n,
            theta_hist[b], chosen[b], wll[b], qsum[b], rmean[b], qmin[b], nreset[b], nfail[b],
            status[b], stop_iter[b],
        )
