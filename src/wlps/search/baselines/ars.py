r"""ARS: augmented random search (Mania, Guy and Recht, NeurIPS 2018), version V2-t.

Algorithm 2 of the paper, read against the code below:

1. sample ``N`` directions :math:`\delta_k` of the shape of the policy matrix :math:`M`, i.i.d.
   standard normal (:meth:`BatchedARS.propose`);
2. roll out, one episode each, the linear policies
   :math:`u = (M \pm \nu \delta_k)\,\mathrm{diag}(\sigma)^{-1}(z - \mu)` on the running
   normalization of the inputs ``z`` (V2), with returns :math:`r_k^\pm`;
3. keep the ``b`` directions with the largest :math:`\max(r_k^+, r_k^-)` (the "-t" of V2-t);
4. step :math:`M \leftarrow M + \frac{\alpha}{b\,\sigma_R} \sum_{k \le b} (r_k^+ - r_k^-)\,\delta_k`,
   with :math:`\sigma_R` the sd of the ``2b`` returns kept (:func:`ars_step`);
5. set :math:`\mu, \sigma` to the mean and sd of *all* the inputs seen so far, this batch's
   included (:class:`RunningMoments`): the next iteration's policies use them.

Inputs and the policy model. ARS acts on the model's features :math:`\phi(x)`: its matrix
:math:`M` lives in normalized coordinates, and each controller is handed to the sampler as the
model's own parameter vector (:func:`model_params`), the linear map of :math:`\phi(x)` whose
output is :math:`M (\phi - \mu)/\sigma`. The model's constant feature (the column named
``"1"``), when it has one, is not normalized: its entry of :math:`M` is a bias, and its
coefficient in the model absorbs :math:`-\sum_j M_j \mu_j / \sigma_j`. (The paper's V2 has no
bias: its code zeroes a zero-variance coordinate; a bias lets ARS span the model's parameters,
so :meth:`BatchedARS.set_params` is exact.) Without a constant feature there is nothing to
absorb the centring, and the inputs are only scaled (:math:`\mu = 0`). An input whose running
sd is below ``1e-7`` is left out (weight 0), as the paper's code does. With a
:class:`~wlps.policies.softmax.SoftmaxPolicy` (Discrete actions) :math:`M` has one row per
action and the policy acts with the argmax of its outputs, as sb3-contrib's ARS does: the
model's logits are the rows minus the reference action's, and the driver's mean policy is the
most probable action, the same argmax.

Episode returns are undiscounted by default (``beta = 1``), the paper's objective; the return
of an episode slot stops at its first episode end (:func:`~.protocol.episode_returns`).
"""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, ParameterError, ShapeError, check, check_kwargs, check_beta
from .protocol import BatchedSearch, check_rng, episode_ends, episode_returns

__all__ = ["ARS", "BatchedARS", "RunningMoments", "ars_step", "model_params", "SD_MIN"]

#: An input whose running sd is below this is left out of the policy (weight 0), as in the
#: paper's code (``std[std < 1e-7] = inf``).
SD_MIN = 1e-7


def ars_step(M, deltas, ret_plus, ret_minus, step_size: float, top: int):
    r"""One ARS V2-t update of the policy matrices (Algorithm 2, line 7).

    .. math::

        M \leftarrow M + \frac{\alpha}{b\,\sigma_R} \sum_{k \in \text{top } b}
            (r_k^+ - r_k^-)\,\delta_k ,

    the top ``b`` directions ordered by :math:`\max(r_k^+, r_k^-)` (ties: the earlier
    direction first), :math:`\sigma_R` the sd (ddof 0, as the paper's code) of the ``2b``
    returns kept. If those returns are all equal, every difference is 0 and ``M`` is unchanged.

    Parameters
    ----------
    M : ndarray (B, r, f)
    deltas : ndarray (B, N, r, f)
        The directions, standard normal (not scaled by the noise :math:`\nu`).
    ret_plus, ret_minus : ndarray (B, N)
        Returns of :math:`M + \nu\delta_k` and :math:`M - \nu\delta_k`.
    step_size : float
        :math:`\alpha`.
    top : int
        ``b``, 1 <= b <= N.

    Returns
    -------
    M_new : ndarray (B, r, f)
    sigma_R : ndarray (B,)
    """
    rp, rm = np.asarray(ret_plus, dtype=float), np.asarray(ret_minus, dtype=float)
    order = np.argsort(-np.maximum(rp, rm), axis=1, kind="stable")[:, :top]
    rp, rm = np.take_along_axis(rp, order, 1), np.take_along_axis(rm, order, 1)
    d = np.take_along_axis(deltas, order[:, :, None, None], 1)
    sigma = np.concatenate([rp, rm], axis=1).std(axis=1)
    scale = np.divide(step_size / top, sigma, out=np.zeros_like(sigma), where=sigma > 0)
    return M + scale[:, None, None] * np.einsum("bk,bkij->bij", rp - rm, d), sigma


class RunningMoments:
    """Mean and variance (ddof 0) of every row seen so far, per trial: the V2 normalization.

    :meth:`add` merges a batch by the parallel (Chan et al.) update of the count, the mean
    and the sum of squared deviations, so the moments equal ``mean`` / ``var`` of all rows
    stacked, in any batching.

    Parameters
    ----------
    B, f : int
        Trials and columns.
    """

    def __init__(self, B: int, f: int):
        self.count = np.zeros(B)
        self.mean = np.zeros((B, f))
        self._m2 = np.zeros((B, f))

    @property
    def var(self) -> np.ndarray:
        """(B, f); 1 where no row was seen yet (the identity normalization)."""
        n = self.count[:, None]
        return np.divide(self._m2, n, out=np.ones_like(self._m2), where=n > 0)

    def add(self, Z, where) -> None:
        """Merge the rows ``Z`` (B, n, f) of the trials ``where`` (B,) bool."""
        n_b = Z.shape[1]
        if n_b == 0:
            return
        mean_b = Z.mean(axis=1)
        m2_b = ((Z - mean_b[:, None, :]) ** 2).sum(axis=1)
        n_a = self.count[:, None]
        n = n_a + n_b
        d = mean_b - self.mean
        w = where[:, None]
        self.mean = np.where(w, self.mean + d * (n_b / n), self.mean)
        self._m2 = np.where(w, self._m2 + m2_b + d**2 * (n_a * n_b / n), self._m2)
        self.count = np.where(where, self.count + n_b, self.count)


def _constant_column(features):
    """Index of the feature named "1" (the bias of every wlps map), or None."""
    names = list(features.names())
    return names.index("1") if "1" in names else None


def _normalization(moments: RunningMoments, const):
    """``(a, mu)`` (B, f): input j enters as ``a_j (phi_j - mu_j)``, ``a = 1/sd`` (0 below
    :data:`SD_MIN`); the constant column has ``a = 1, mu = 0``; with no constant column
    ``mu = 0`` (nothing absorbs a centring)."""
    sd = np.sqrt(moments.var)
    a = np.divide(1.0, sd, out=np.zeros_like(sd), where=sd >= SD_MIN)
    mu = moments.mean.copy()
    if const is None:
        mu[:] = 0.0
    else:
        a[:, const], mu[:, const] = 1.0, 0.0
    return a, mu


def model_params(model, M, a, mu, const, tail=None) -> np.ndarray:
    r"""The model's parameter vectors of the ARS matrices ``M``: (B, ..., r, f) -> (B, ..., p).

    The linear map :math:`W` of :math:`\phi(x)` with :math:`W\phi = M\,\mathrm{diag}(a)(\phi - \mu)`:
    :math:`W_j = a_j M_j`, and the constant column ``const`` (whose ``a = 1, mu = 0``) takes
    :math:`M_c - \sum_j a_j \mu_j M_j`. A Gaussian model's coefficients are the rows of ``W``
    (then ``tail`` (B, t), its fixed variances if it learns them); a softmax model's are the rows
    of its free actions minus the reference action's (its logits relative to the reference).
    ``a``, ``mu`` (B, f) are broadcast over the middle axes.
    """
    extra = M.ndim - 3
    shape = (a.shape[0],) + (1,) * extra + (1, a.shape[1])
    a_, mu_ = a.reshape(shape), mu.reshape(shape)
    W = M * a_
    if const is not None:
        W[..., const] = M[..., const] - np.sum(W * mu_, axis=-1)
    if hasattr(model, "free_actions"):
        W = W[..., list(model.free_actions), :] - W[..., model.reference: model.reference + 1, :]
    p = W.reshape(W.shape[:-2] + (-1,))
    if tail is not None and tail.shape[-1]:
        p = np.concatenate([p, np.broadcast_to(tail.reshape((tail.shape[0],) + (1,) * extra + tail.shape[1:]),
                                               p.shape[:-1] + tail.shape[-1:])], axis=-1)
    return p


class BatchedARS:
    """ARS V2-t on ``B`` trials at once; trial b draws its directions from ``rngs[b]``.

    The state of a trial is its matrix ``M_`` (B, r, f) in normalized coordinates and the
    running moments of its inputs ``moments_``; :attr:`params` is ``M_`` as the model's
    parameters (:func:`model_params`). Each iteration acts with ``M + nu d_1, M - nu d_1,
    M + nu d_2, ...`` (one episode each, :attr:`episodes` = 2N), takes the step
    :func:`ars_step`, then merges the iteration's inputs into the moments.

    Parameters
    ----------
    model : LinearGaussianPolicy or SoftmaxPolicy
        Its features are ARS's inputs (see the module docstring).
    start : array_like (B, p)
        Initial parameters, in the model's layout.
    rngs : sequence of B numpy.random.Generator
    directions, top, step_size, noise, beta : see :class:`ARS`.
    """

    action_noise = False

    def __init__(self, model, start, rngs, *, directions: int = 8, top: int | None = None,
                 step_size: float = 0.02, noise: float = 0.05, beta: float = 1.0):
        check("directions", directions, Interval(1, None, integer=True))
        top = directions if top is None else top
        check("top", top, Interval(1, directions, integer=True), f"Use 1 <= top <= directions = {directions}.")
        check("step_size", step_size, Interval(0.0, None, closed="neither"))
        check("noise", noise, Interval(0.0, None, closed="neither"))
        check_beta(beta, episodic=True)
        self.model = model
        self.rngs = [check_rng(g) for g in rngs]
        self.directions, self.top, self.episodes = int(directions), int(top), 2 * int(directions)
        self.step_size, self.noise, self.beta = float(step_size), float(noise), float(beta)
        self._f = int(model.n_features)
        self._rows = int(model.n_actions) if hasattr(model, "free_actions") else int(model.d_u)
        self._const = _constant_column(model.features)
        theta = np.array(start, dtype=float)
        if theta.ndim != 2 or theta.shape[1] != model.n_params:
            raise ShapeError(f"start must be (B, {model.n_params}), one parameter vector of the model per "
                             f"trial; got {theta.shape}.")
        if len(self.rngs) != theta.shape[0]:
            raise ParameterError(f"rngs must hold one generator per trial ({theta.shape[0]}); got {len(self.rngs)}.")
        B = theta.shape[0]
        self._tail = theta[:, self._coefs:].copy()  # a learned variance stays at its start
        self.moments_ = RunningMoments(B, self._f)
        self.M_ = np.zeros((B, self._rows, self._f))
        self.info = {}
        self.reason = np.full(B, "", dtype=object)
        self.set_params(theta)

    @property
    def _coefs(self) -> int:
        return self._f * (self._rows - 1 if hasattr(self.model, "free_actions") else self._rows)

    def _params_of(self, M) -> np.ndarray:
        a, mu = _normalization(self.moments_, self._const)
        return model_params(self.model, M, a, mu, self._const, self._tail)

    @property
    def params(self) -> np.ndarray:
        return self._params_of(self.M_)

    def estimate(self) -> np.ndarray:
        return self.params

    def set_params(self, params) -> None:
        """Move every trial's policy to ``params`` (B, p), keeping its moments: the inverse of
        :func:`model_params` (a softmax's reference row of ``M`` at 0; an input left out keeps
        its entry of ``M``)."""
        p = np.array(params, dtype=float)
        if p.shape != (self.M_.shape[0], self.model.n_params):
            raise ShapeError(f"params must have shape {(self.M_.shape[0], self.model.n_params)}; got {p.shape}.")
        B, f = p.shape[0], self._f
        if hasattr(self.model, "free_actions"):
            W = np.zeros((B, self._rows, f))
            W[:, list(self.model.free_actions)] = p[:, :self._coefs].reshape(B, self._rows - 1, f)
        else:
            W = p[:, :self._coefs].reshape(B, self._rows, f)
        a, mu = _normalization(self.moments_, self._const)
        used = (a > 0)[:, None, :]
        M = np.where(used, W / np.where(used, a[:, None, :], 1.0), self.M_)
        if self._const is not None:
            M[..., self._const] = W[..., self._const] + np.sum(a[:, None, :] * M * mu[:, None, :], axis=-1)
        self.M_ = M
        self._tail = p[:, self._coefs:].copy()

    def propose(self):
        shape = (self.directions, self._rows, self._f)
        self._deltas = np.stack([g.standard_normal(shape) for g in self.rngs])
        nd = self.noise * self._deltas
        pairs = np.stack([self.M_[:, None] + nd, self.M_[:, None] - nd], axis=2)  # (B, N, 2, r, f)
        table = pairs.reshape((pairs.shape[0], self.episodes) + pairs.shape[3:])
        return self._params_of(table)

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        R = np.asarray(R, dtype=float)
        B, n = R.shape
        alive = np.asarray(alive, dtype=bool)
        ret = episode_returns(R.reshape(B, self.episodes, n // self.episodes), self.beta,
                              episode_ends(n, self.episodes, terminated, truncated))
        new, sigma = ars_step(self.M_, self._deltas, ret[:, 0::2], ret[:, 1::2], self.step_size, self.top)
        Z = self._inputs(X)
        ok = alive & np.all(np.isfinite(new), axis=(1, 2)) & np.all(np.isfinite(Z), axis=(1, 2))
        self.reason = np.where(ok | ~alive, "", "diverged").astype(object)
        self.M_ = np.where(ok[:, None, None], new, self.M_)
        self.moments_.add(np.where(ok[:, None, None], Z, 0.0), ok)  # V2: after the step
        self.info = {"sigma_R": sigma, "mean_return": ret.mean(axis=1)}
        return ok

    def _inputs(self, X) -> np.ndarray:
        """The model's features of every state row, (B, n, f)."""
        X = np.asarray(X, dtype=float)
        B, n = X.shape[:2]
        flat = X.reshape(B * n, -1)
        with np.errstate(all="ignore"):
            Z = self.model.features.transform(np.where(np.isfinite(flat), flat, 0.0))
        Z = Z.reshape(B, n, self._f)
        return np.where(np.isfinite(flat).all(axis=1).reshape(B, n, 1), Z, np.nan)


class ARS(BatchedSearch):
    """Augmented random search, V2-t (Mania, Guy and Recht 2018, Algorithm 2).

    A finite-difference random search on the matrix of a linear policy of normalized inputs
    (module docstring): each iteration acts with ``M = 2 * directions`` policies, one episode
    each (``ask()`` returns the table), and ``params`` is the current matrix as the model's
    parameters. The update is :class:`BatchedARS` with one trial.

    Parameters
    ----------
    model, start : the policy model and its initial parameters.
    rng : numpy.random.Generator
        Draws the directions.
    directions : int
        ``N``, directions per iteration (episodes = 2N).
    top : int or None
        ``b``, the directions kept (None: all N, sb3-contrib's default ``n_top = n_delta``).
    step_size : float > 0
        :math:`\\alpha` (sb3-contrib's default ``learning_rate = 0.02``).
    noise : float > 0
        :math:`\\nu`, the sd of the perturbations (sb3-contrib's default ``delta_std = 0.05``).
    beta : float in [0, 1]
        Discount of the episode returns (1: undiscounted, the paper's).
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.

    Attributes
    ----------
    M_ : ndarray (r, f)
        The policy matrix in normalized coordinates.
    moments_ : RunningMoments
        The running mean and variance of the inputs (one trial).
    """

    def __init__(self, model, start, *, rng: np.random.Generator, directions: int = 8,
                 top: int | None = None, step_size: float = 0.02, noise: float = 0.05, beta: float = 1.0,
                 max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("ARS", kwargs, [])
        self._settings = {"directions": directions, "top": top, "step_size": step_size, "noise": noise,
                          "beta": beta}
        self.rng = check_rng(rng)
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        m = self._method
        self.directions, self.top, self.step_size, self.noise, self.beta = (
            m.directions, m.top, m.step_size, m.noise, m.beta)

    def _make_method(self, start):
        return BatchedARS(self.model, start, [self.rng], **self._settings)

    @property
    def M_(self) -> np.ndarray:
        return self._method.M_[0].copy()

    @property
    def moments_(self) -> RunningMoments:
        return self._method.moments_
