r"""Array primitives of the WLPS M-step: one weighted solve, with a leading trial axis.

Every weighted fit in wlps goes through :func:`weighted_solve`: the per-trial
:func:`~wlps.estimation.weighted_mle` (which validates its inputs and wraps the result), the
batched baselines, the selecting search, the theory checks and the benchmarks. The fused numba
kernel (:mod:`wlps.search._fused`) is the only other solver; it is the accelerator of one
configuration and is tested against this function.

For a Gaussian policy linear in features, ``u ~ N(Theta^T phi(x), Sigma)``, the estimating
equation (7) ``sum_i w_i psi_theta(x_i, u_i) = 0`` is the weighted normal equation

.. math::

    \Big(\sum_i w_i \phi_i \phi_i^\top\Big) \Theta = \sum_i w_i \phi_i u_i^\top ,

whatever the (fixed) covariance. It is solved without forming the Gram matrix when every weight
is non-negative: QR of the column-scaled ``sqrt(w) Phi``, so that the conditioning of the design
is not squared.

Weights
-------
Only the ratios of the weights matter. With negative entries the weighted likelihood is
maximised by the root only while ``sum_i w_i phi_i phi_i^T`` is positive definite
(``negative="allow"``); ``negative="solve"`` takes the root of eq. (7) whenever it exists, even
at a saddle of the weighted likelihood.
"""

from __future__ import annotations

import numpy as np

__all__ = ["weighted_solve", "nested_weighted_solve", "weighted_moments", "MAX_COND"]

#: Largest condition number of the column-scaled weighted design accepted as full rank.
MAX_COND = 1e12

NEGATIVE = ("allow", "solve")


def weighted_moments(Phi, U, w):
    """``G = sum_i w_i phi_i phi_i^T`` (..., f, f) and ``b = sum_i w_i phi_i u_i`` (..., f[, d_u]).

    ``Phi`` (..., n, f), ``U`` (..., n) or (..., n, d_u), ``w`` (..., n).
    """
    Phi = np.asarray(Phi, dtype=float)
    w = np.asarray(w, dtype=float)
    U = np.asarray(U, dtype=float)
    wPhi = w[..., :, None] * Phi
    G = np.swapaxes(wPhi, -1, -2) @ Phi
    if U.ndim == Phi.ndim - 1:
        b = np.einsum("...ni,...n->...i", wPhi, U)
    else:
        b = np.swapaxes(wPhi, -1, -2) @ U
    return G, b


def weighted_solve(Phi, U, w, *, negative: str = "allow", max_cond: float = MAX_COND):
    r"""Root of the weighted normal equation (eq. 7) for every leading index.

    Parameters
    ----------
    Phi : ndarray (..., n, f)
        Features ``phi(x_i)``.
    U : ndarray (..., n) or (..., n, d_u)
        Actions.
    w : ndarray (..., n)
        Reward weights (e.g. ``Q_i^beta``).
    negative : {"allow", "solve"}
        With some ``w_i < 0``: "allow" accepts the root only while the weighted Gram is positive
        definite (the root is then the maximum of the weighted likelihood); "solve" accepts it
        whenever the system is non-singular.
    max_cond : float
        Largest condition number of the column-scaled ``sqrt|w| Phi`` accepted as full rank.

    Returns
    -------
    theta : ndarray (..., f) or (..., f, d_u)
        NaN where ``ok`` is False.
    ok : ndarray of bool (...,)
        False where the weights sum to <= 0, a feature is zero on every weighted row, the design
        is numerically rank deficient, or (negative weights) the Gram fails the ``negative`` rule.
    cond : ndarray (...,)
        Condition number of the column-scaled weighted design (inf where singular).
    """
    Phi = np.asarray(Phi)
    return nested_weighted_solve(Phi, U, w, (Phi.shape[-1],), negative=negative,
                                 max_cond=max_cond)[0]


def nested_weighted_solve(Phi, U, w, sizes, *, negative: str = "allow", max_cond: float = MAX_COND):
    r""":func:`weighted_solve` for the nested designs ``Phi[..., :f]``, every ``f`` in ``sizes``.

    One QR of the column-scaled full design serves every leading block: the QR of the first
    ``f`` columns is the leading block of the full one (nested polynomial models, for example).
    Returns a list of ``(theta, ok, cond)``, one per size, each exactly what
    :func:`weighted_solve` returns for ``Phi[..., :f]``.
    """
    if negative not in NEGATIVE:
        raise ValueError(f"negative must be one of {NEGATIVE}; got {negative!r}.")
    Phi = np.asarray(Phi, dtype=float)
    w = np.asarray(w, dtype=float)
    U = np.asarray(U, dtype=float)
    single = U.ndim == Phi.ndim - 1
    Um = U[..., None] if single else U
    sw = np.sqrt(np.abs(w))
    A = sw[..., :, None] * Phi
    scale = np.sqrt(np.einsum("...ni,...ni->...i", A, A))
    positive = scale > 0
    base_ok = np.sum(w, axis=-1) > 0
    scale = np.where(positive, scale, 1.0)
    Q, R = np.linalg.qr(A / scale[..., None, :])
    rhs_full = np.swapaxes(Q, -1, -2) @ ((np.sign(w) * sw)[..., :, None] * Um)
    neg = np.any(w < 0, axis=-1)
    M_full = None
    if np.any(neg):
        # sum w phi phi^T ~ R^T (Q^T S Q) R with S = diag(sign w): PD iff M = Q^T S Q is
        M_full = np.swapaxes(Q, -1, -2) @ (np.sign(w)[..., :, None] * Q)
    out = []
    for f in sizes:
        Rf = R[..., :f, :f]
        ok = base_ok & np.all(positive[..., :f], axis=-1)
        sv = np.linalg.svd(Rf, compute_uv=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond = np.where(sv[..., -1] > 0, sv[..., 0] / sv[..., -1], np.inf)
        ok &= cond < max_cond
        rhs = rhs_full[..., :f, :]
        eye = np.broadcast_to(np.eye(f), Rf.shape)
        if M_full is not None:
            M = np.where(neg[..., None, None], M_full[..., :f, :f], eye)
            ev = np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, -1, -2)))
            if negative == "allow":
                good = ev[..., 0] > 0
            else:
                good = np.min(np.abs(ev), axis=-1) > 1e-12 * np.max(np.abs(ev), axis=-1)
            ok &= good | ~neg
            Msafe = np.where((ok & neg)[..., None, None], M, eye)
            rhs = np.where(neg[..., None, None], np.linalg.solve(Msafe, rhs), rhs)
        coef = np.linalg.solve(np.where(ok[..., None, None], Rf, eye), rhs) / scale[..., :f, None]
        ok &= np.all(np.isfinite(coef), axis=(-2, -1))
        theta = np.where(ok[..., None, None], coef, np.nan)
        out.append((theta[..., 0] if single else theta, ok, cond))
    return out
