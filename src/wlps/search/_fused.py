"""Fused numba kernel: Algorithms 1 and 2 on the paper's LQG with nested polynomial models.

This is the accelerator of exactly one configuration of the readable search:
:class:`~wlps.search.selecting.SelectingWLPS` with candidates
``LinearGaussianPolicy(Polynomial(k))`` on :class:`~wlps.envs.lqg.LQGTask`, weights
``Q^beta`` (``DiscountedReturns``), the paper's learner (``learner=None``) and
``select_every=1`` (a single candidate is :class:`~wlps.search.wlps.WLPS`, Algorithm 1). It does,
per trial and per iteration, what that search does with ``LQGSampler -> discounted_returns ->
select_model -> argmax``, but in one pass and without temporaries, so that figure-scale runs
(10^8 env steps) take seconds. ``tests/search/test_selecting.py`` replays the readable update
along every kernel chain for all 200 iterations (both readings, every criterion, every
negative-weights policy, the bound flags); ``tests/search/test_batched.py`` checks the records
primitive by primitive. Its numerics differ in one deliberate way: it solves the normal
equations (a Cholesky of the Hankel moments) where the readable path uses QR, so it accepts a
design only up to a condition number of ~1e6 (the readable path up to 1e12).

Nested polynomial models share one weighted Gram matrix: the order-k design is the leading
block of the order-K one, whose entries are the Hankel moments ``M_p = sum_i w_i x_i^p``, and
the weighted residual sum of squares is ``S_uu - theta^T b`` at the solution, so every
candidate's weighted log-likelihood follows from 3K+2 sums. The Cholesky factor of the order-k
block is the leading block of the order-K factor, so one factorization serves every candidate.

Where the time goes (default Figure 1, per trial of 2 chains x 200 x 200 samples): the rollout
is a serial chain (x_{i+1} needs x_i through the order-5 Horner sum), so the chains of
``LANE_TRIALS`` trials run as interleaved *lanes* whose dependencies overlap in the CPU; the
moments keep their sums in registers for 3 <= K <= 5. Every lane still does exactly the
floating-point operations of a lone chain, in the same order: the numbers are bit-identical
to a chain-by-chain loop and do not depend on the grouping.

Each chain is independent and consumes only its trial's noise, so results do not depend on
chunking or on the number of threads. Every function is compiled without the GIL and without
numba's ``parallel`` machinery (whose thread pool is process-global and whose cached code is
slower to load): the caller runs blocks of trials on its own threads.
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
def draw_normals(rng, out):
    """Fill the 1-D ``out`` with standard normals from the ``np.random.Generator`` ``rng``.

    The same numbers, in the same order, as ``rng.standard_normal(out=out)``, and the
    generator advances the same way: numba's ``standard_normal`` is a port of numpy's ziggurat
    on the same bit generator. It runs ~2.7x faster (inlined; numpy's fill calls a C function
    per draw), which matters because the noise is half of the work of ``wlps figure1``.
    ``tests/search/test_fused_noise.py`` checks bit-equality.
    """
    for i in range(out.shape[0]):
        out[i] = rng.standard_normal()


@numba.njit(cache=True, nogil=True)
def _solve_order_lu(M, b, k, theta_out, d, A, y):
    """Root of the (k+1)x(k+1) system whatever the sign of the weights (partial pivoting on the
    matrix scaled by sqrt|diag|); return the smallest |pivot| relative to the largest (<=0:
    singular)."""
    p = k + 1
    for a in range(p):
        v = abs(M[2 * a])
        if not v > 0.0:
            return -1.0
        d[a] = math.sqrt(v)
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


@numba.njit(inline="always")
def _moment_sums(w, x, u, nb, nm, acc):
    """Add ``w_i x_i^p`` to ``acc[p]`` (p < nm) and ``w_i u_i x_i^p`` to ``acc[nm + p]`` (p < nb),
    i in order; return ``sum_i w_i u_i^2``. Inlined, so constant ``nb, nm`` are constant loop
    bounds for the compiler."""
    suu = 0.0
    for i in range(w.shape[0]):
        wi = w[i]
        xi = x[i]
        wu = wi * u[i]
        suu += wu * u[i]
        xp = 1.0
        for p in range(nb):
            acc[p] += wi * xp
            acc[nm + p] += wu * xp
            xp *= xi
        for p in range(nb, nm):
            acc[p] += wi * xp
            xp *= xi
    return suu


@numba.njit(inline="always")
def _split_sums(acc, nm, K, M, bb):
    """``M_p = acc[p]`` (p <= 2K), ``b_p = acc[nm + p]`` (p <= K)."""
    for p in range(2 * K + 1):
        M[p] = acc[p]
    for p in range(K + 1):
        bb[p] = acc[nm + p]


@numba.njit(cache=True, nogil=True)
def _moments(w, x, u, K, M, bb):
    """Weighted Hankel moments ``M_p = sum_i w_i x_i^p`` (p <= 2K), ``b_p = sum_i w_i u_i x_i^p``
    (p <= K); returns ``sum_i w_i u_i^2``. Sums run over i in order (the result is bit-exact).

    For 3 <= K <= 5 the sums run up to order 5 with constant bounds, so that the compiler keeps
    all 17 in registers (twice as fast; the extra moments are not used)."""
    if 3 <= K <= 5:
        acc5 = np.zeros(17)
        suu = _moment_sums(w, x, u, 6, 11, acc5)
        _split_sums(acc5, 11, K, M, bb)
        return suu
    acc = np.zeros(3 * K + 2)
    suu = _moment_sums(w, x, u, K + 1, 2 * K + 1, acc)
    _split_sums(acc, 2 * K + 1, K, M, bb)
    return suu


@numba.njit(cache=True, nogil=True)
def _cholesky_nested(M, kmax, d, L):
    """Cholesky factor of the scaled Hankel Gram of order ``kmax``, row by row.

    Row i of the factor uses only rows <= i, so the order-k factor of every nested model is the
    leading block: one factorization serves all candidates, with the same numbers as a separate
    factorization per order. Returns the largest order k whose leading block is
    positive definite (every pivot above PIVOT_TOL; -1 if none).
    """
    for i in range(kmax + 1):
        if not M[2 * i] > 0.0:
            return i - 1
        d[i] = math.sqrt(M[2 * i])
        for j in range(i + 1):
            s = M[i + j] / (d[i] * d[j])
            for q in range(j):
                s -= L[i, q] * L[j, q]
            if i == j:
                if not s > PIVOT_TOL:
                    return i - 1
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    return kmax


@numba.njit(cache=True, nogil=True)
def _forward_nested(L, d, b, kok, yf):
    """Forward substitution ``L yf = b / d`` up to order ``kok`` (a prefix of every order's)."""
    for i in range(kok + 1):
        s = b[i] / d[i]
        for q in range(i):
            s -= L[i, q] * yf[q]
        yf[i] = s / L[i, i]


@numba.njit(cache=True, nogil=True)
def _back_nested(L, d, yf, k, y, theta_out):
    """Back substitution of the order-k model from the shared forward solution."""
    for i in range(k + 1):
        y[i] = yf[i]
    for i in range(k, -1, -1):
        s = y[i]
        for q in range(i + 1, k + 1):
            s -= L[q, i] * y[q]
        y[i] = s / L[i, i]
    for i in range(k + 1):
        theta_out[i] = y[i] / d[i]


@numba.njit(cache=True, nogil=True)
def _run_block(
    z, theta0, cand, crit, n, beta, c, sigma_u, sigma_w, init_mean, init_sd, carry,
    reset_bound, action_bound, div_bound, neg_mode, ln_n,
    theta_hist, chosen, wll, qsum, rmean, qmin, nreset, nfail, status, stop_iter,
):
    """Every chain of every trial of the block, as interleaved lanes.

    A lane is one (trial, chain). The rollouts and the Q recursions of all lanes advance one
    sample at a time together: each lane's serial dependency (x_{i+1} on x_i, Q_i on Q_{i+1})
    is long, and independent lanes overlap in the CPU. Every lane does exactly the operations
    of a lone chain, in the same order, so the numbers do not depend on the grouping.
    """
    n_trials = z.shape[0]
    n_chains = theta0.shape[0]
    nl = n_trials * n_chains
    P = theta0.shape[1]
    K = P - 1
    n_iter = z.shape[1]
    sigma2 = sigma_u * sigma_u
    X = np.empty((nl, n))
    U = np.empty((nl, n))
    R = np.empty((nl, n))
    M = np.empty(2 * K + 1)
    bb = np.empty(K + 1)
    th = np.empty(P)
    cur = np.empty((nl, P))
    best = np.empty(P)
    sd = np.empty(P)  # scratch of the solves
    sA = np.empty((P, P))
    sy = np.empty(P)
    yf = np.empty(P)
    order = np.empty(nl, dtype=np.int64)
    kc = np.empty(nl, dtype=np.int64)  # largest candidate order of the lane's chain
    alive = np.empty(nl, dtype=np.bool_)
    running = np.empty(nl, dtype=np.bool_)
    xs = np.empty(nl)  # the state of each lane (carried over between iterations)
    resets = np.empty(nl, dtype=np.int64)
    rs = np.empty(nl)
    qv = np.empty(nl)
    qm = np.empty(nl)
    ltr = np.empty(nl, dtype=np.int64)  # the trial and chain of each lane (no division in loops)
    lch = np.empty(nl, dtype=np.int64)
    for l in range(nl):
        ltr[l] = l // n_chains
        lch[l] = l - ltr[l] * n_chains
    for l in range(nl):
        tr = ltr[l]
        ch = lch[l]
        for j in range(P):
            cur[l, j] = theta0[ch, j]
            theta_hist[tr, ch, 0, j] = cur[l, j]
        o = K
        while o > 0 and cur[l, o] == 0.0:
            o -= 1
        order[l] = o
        k_ = K
        while k_ > 0 and not cand[ch, k_]:
            k_ -= 1
        kc[l] = k_
        alive[l] = True
        xs[l] = 0.0
    n_alive = nl
    for t in range(n_iter):
        if n_alive == 0:
            break
        for l in range(nl):
            tr = ltr[l]
            running[l] = alive[l]
            if not (carry and t > 0):
                xs[l] = init_mean + init_sd * z[tr, t, 0]
            resets[l] = 0
            rs[l] = 0.0
        for i in range(n):
            for l in range(nl):
                if not running[l]:
                    continue
                tr = ltr[l]
                x = xs[l]
                o = order[l]
                mu = cur[l, o]
                for j in range(o - 1, -1, -1):
                    mu = mu * x + cur[l, j]
                u = mu + sigma_u * z[tr, t, 1 + i]
                X[l, i] = x
                U[l, i] = u
                ua = u  # the applied action (saturated when an action bound is set)
                if action_bound > 0.0:
                    if ua > action_bound:
                        ua = action_bound
                    elif ua < -action_bound:
                        ua = -action_bound
                r = c - x * x - ua * ua
                R[l, i] = r
                rs[l] += r
                zw = z[tr, t, 1 + n + i]
                xn = x + ua + sigma_w * zw
                if reset_bound > 0.0 and abs(xn) > reset_bound:
                    xn = zw
                    resets[l] += 1
                if not abs(xn) <= div_bound:
                    running[l] = False
                    continue
                xs[l] = xn
        # Q_i = r_i + beta Q_{i+1}, reusing R in place
        for l in range(nl):
            qv[l] = 0.0
            qm[l] = np.inf
        for i in range(n - 1, -1, -1):
            for l in range(nl):
                if running[l]:
                    q = R[l, i] + beta * qv[l]
                    qv[l] = q
                    R[l, i] = q
                    if q < qm[l]:
                        qm[l] = q
        for l in range(nl):
            if not alive[l]:
                continue
            tr = ltr[l]
            ch = lch[l]
            if not running[l]:  # diverged in this rollout
                status[tr, ch] = 1
                stop_iter[tr, ch] = t
                alive[l] = False
                n_alive -= 1
                continue
            nreset[tr, ch, t] = resets[l]
            rmean[tr, ch, t] = rs[l] / n
            qmin[tr, ch, t] = qm[l]
            if not (qm[l] >= 0.0 or neg_mode > 0):
                status[tr, ch] = 2
                stop_iter[tr, ch] = t
                alive[l] = False
                n_alive -= 1
                continue
            kl = kc[l]
            suu = _moments(R[l], X[l], U[l], kl, M, bb)
            qs = M[0]
            qsum[tr, ch, t] = qs
            if not qs > 0.0:
                status[tr, ch] = 2
                stop_iter[tr, ch] = t
                alive[l] = False
                n_alive -= 1
                continue
            lu = neg_mode == 2 and qm[l] < 0.0
            if not lu:
                kok = _cholesky_nested(M, kl, sd, sA)
                _forward_nested(sA, sd, bb, kok, yf)
            best_score = -np.inf
            best_k = -1
            for k in range(kl + 1):
                if not cand[ch, k]:
                    continue
                if lu:
                    ok = _solve_order_lu(M, bb, k, th, sd, sA, sy) > 0.0
                else:
                    ok = k <= kok
                    if ok:
                        _back_nested(sA, sd, yf, k, sy, th)
                if not ok:
                    # no maximiser of this candidate's weighted likelihood on this sample: it
                    # cannot be selected this iteration
                    nfail[tr, ch, t] += 1
                    continue
                rss = suu
                for j in range(k + 1):
                    rss -= th[j] * bb[j]
                if rss < 0.0:
                    rss = 0.0
                ll = -0.5 * (qs * (_LOG_2PI + math.log(sigma2)) + rss / sigma2)
                wll[tr, ch, t, k] = ll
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
                status[tr, ch] = 2 if qm[l] < 0.0 else 3
                stop_iter[tr, ch] = t
                alive[l] = False
                n_alive -= 1
                continue
            chosen[tr, ch, t] = best_k
            order[l] = best_k
            for j in range(P):
                cur[l, j] = best[j]
                theta_hist[tr, ch, t + 1, j] = best[j]
    for l in range(nl):
        tr = ltr[l]
        ch = lch[l]
        if status[tr, ch] != 0:
            # freeze the history at the last valid parameters
            for tt in range(stop_iter[tr, ch] + 1, n_iter + 1):
                for j in range(P):
                    theta_hist[tr, ch, tt, j] = cur[l, j]


#: Trials whose chains run as interleaved lanes of one :func:`_run_block` call.
LANE_TRIALS = 2


@numba.njit(cache=True, nogil=True)
def run_chunk(
    z, theta0, cand, crit, n, beta, c, sigma_u, sigma_w, init_mean, init_sd, carry,
    reset_bound, action_bound, div_bound, neg_mode,
    theta_hist, chosen, wll, qsum, rmean, qmin, nreset, nfail, status, stop_iter,
):
    """Run every chain of every trial in the chunk, LANE_TRIALS trials at a time.

    z: (T, I, 2n+1) noise; theta0: (C, K+1) start of each chain; cand: (C, K+1) bool candidate
    orders of each chain; crit: (C,) criterion codes. Outputs lead with the trial axis T.
    """
    ln_n = math.log(n)
    T = z.shape[0]
    for b0 in range(0, T, LANE_TRIALS):
        b1 = min(b0 + LANE_TRIALS, T)
        _run_block(
            z[b0:b1], theta0, cand, crit, n, beta, c, sigma_u, sigma_w, init_mean, init_sd, carry,
            reset_bound, action_bound, div_bound, neg_mode, ln_n,
            theta_hist[b0:b1], chosen[b0:b1], wll[b0:b1], qsum[b0:b1], rmean[b0:b1],
            qmin[b0:b1], nreset[b0:b1], nfail[b0:b1], status[b0:b1], stop_iter[b0:b1],
        )
