r"""Training on a Gymnasium task: WLPS with model selection, a baseline, or parameter-space WLPS.

:func:`train` is a *configuration* of :class:`~wlps.search.selecting.SelectingWLPS` (Algorithm 2
on the ask/tell loop), not a loop of its own:

1. the first batch is sampled with the zero policy (uniform actions for a softmax policy, mean
   0 for a Gaussian one; it is the first ``ask()`` of every candidate at zero parameters);
2. the candidates are :func:`~wlps.features.feature_families` of ``features`` fitted on that
   batch's states (standardization, RBF/Fourier bandwidths), one policy model each;
3. every iteration fits and scores every candidate on the batch (eq. 7, eq. 12, the
   ``criterion``); the selected model is updated by the learner (``paper``: its weighted MLE;
   ``recommended``: :class:`~wlps.search.proximal.ProximalWLPS`) and samples the next batch
   through :class:`~wlps.rollout.VectorEnvSampler`.

Weights. The candidates are fitted and scored on :class:`~wlps.search.weightings.RankReturns`
of ``Q^beta`` by default (``options["weighting"]``): ranks are invariant to any increasing
transformation of the rewards, a constant shift included, so rewards of any sign need no
hand-set offset (Pendulum's are all <= 0, MountainCar's mostly < 0). The recommended learner
steps on :class:`~wlps.search.weightings.Advantages` (``Q`` minus a value fitted on the batch;
the constant feature of the value removes any shift as well).

Episode ends. ``Q^beta`` stops at every ``terminated`` row (the future reward is truly 0) and
at every ``truncated`` one (a time limit, or the end of a sub-environment's segment of the
batch), without bootstrapping: a row ``k`` steps before a truncation misses
``beta^(k+1) V(x_end)``, so ``Q`` is biased low over the last ~``1 / (1 - beta)`` steps before a
time limit (CartPole at 500 steps, beta = 0.99: the last ~100 steps of a full episode).
Under rank weights this lowers the weight of those rows whatever their action, which slows the
update near the time limit but does not reverse it. Evaluation returns are undiscounted sums
over whole episodes and are not affected.

Budget. Every env step is counted (``VectorEnvSampler.env_steps``: autoreset steps of a
NEXT_STEP vector env too); evaluation steps are counted apart and never in ``samples``.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from .._validation import ParameterError
from .config import GymRunConfig
from .evaluation import PROBE_STREAM, Evaluation, evaluate
from .learners import _learner, _weighting, _zero_model, candidate_models, controller_models
from .options import _option
from .task import check_task, episode_length, make_env, registered_id


@dataclass(frozen=True)
class GymRunResult:
    """What :func:`train` returns.

    Attributes
    ----------
    config : GymRunConfig
    names, n_params : the candidates (``"family:size"``) and their parameter counts.
    model_index : int  -- the final model (an index into ``names``); ``model`` it.
    params : ndarray  -- its parameters (the learner's report, e.g. the averaged iterate).
    returns : ndarray (n_iter,)
        Mean undiscounted return of the episodes that ended during each iteration's sample
        (NaN where none did).
    winners : ndarray (n_iter,) of int  -- the model selected at each iteration (-1: failed).
    env_steps : ndarray (n_iter,) of int  -- env steps counted after each iteration's sample.
    first_states : ndarray (samples, d_x)  -- the states the features were fitted on.
    stop_reason : str
    evaluation : Evaluation or None  -- None from a :class:`TrainingRun` not asked to evaluate.
    wall_s : float  -- training time (evaluation excluded).
    race : RaceRecord or None
        With ``criterion="race"``: what the race did (:class:`~wlps.search.race.RaceRecord`);
        ``returns``, ``winners`` and ``env_steps`` are then per round (the leader's batch).
    """

    config: GymRunConfig
    names: tuple
    n_params: tuple
    model_index: int
    model: object
    params: np.ndarray
    returns: np.ndarray
    winners: np.ndarray
    env_steps: np.ndarray
    first_states: np.ndarray
    stop_reason: str
    evaluation: Evaluation
    wall_s: float
    race: object = None

    @property
    def samples(self) -> int:
        """Every env step of training."""
        return int(self.env_steps[-1]) if self.env_steps.size else 0

    @property
    def model_name(self) -> str:
        return self.names[self.model_index]

    def policy(self):
        return self.model.bind(self.params)


def _single_blas(fn):
    """Run ``fn`` with BLAS limited to one thread (``threadpoolctl``; the caller's limits are
    restored after). A run's matrices are tiny (at most a few thousand rows by tens of columns),
    so a BLAS thread pool only spins beside the env: a library call of :func:`train` on
    Pendulum-v1 took 24-26 s of CPU for 12-14 s of wall time with OpenBLAS's default pool on 2
    cores, and 12-14 s of CPU with one thread (docs/gymnasium.md). The CLI sets
    ``OPENBLAS_NUM_THREADS=1`` before numpy loads; this gives library callers the same."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return run


class _SamplerPool:
    """The sampler of every race stream (:class:`~wlps.search.driver.Request` ``key``): stream
    0 is the sampler that drew the first batch; stream ``k >= 1`` is made on its first request
    by ``make(k)`` (its own vector env and random numbers)."""

    def __init__(self, first, make):
        self._samplers, self._make = {0: first}, make

    def __call__(self, request):
        k = request.key
        if k not in self._samplers:
            self._samplers[k] = self._make(k)
        return self._samplers[k](request.policy)

    @property
    def env_steps(self) -> int:
        """Every env step of every stream."""
        return sum(s.env_steps for s in self._samplers.values())

    def close(self) -> None:
        for s in self._samplers.values():
            s.envs.close()


def _evaluate(cfg, policy) -> Evaluation:
    """:func:`evaluate` of ``policy`` as ``cfg`` asks: its env (made with its ``env_kwargs``),
    episodes, evaluation seed and stochastic or deterministic actions. Every training path's
    evaluation, so that none can drift from the others."""
    return evaluate(policy, cfg.env, cfg.eval_episodes, cfg.eval_seed, stochastic=cfg.stochastic,
                    env_kwargs=cfg.env_kwargs)


def _race_settings(cfg) -> dict:
    return {"delta": _option(cfg, "race_delta"), "window": _option(cfg, "race_window"),
            "min_batches": _option(cfg, "race_min_batches"), "deadline": _option(cfg, "race_deadline"),
            "deadline_rule": _option(cfg, "race_rule")}


class _DeadlineProbe:
    """The race's deadline probe (:class:`~wlps.search.race.Race` ``probe``): ``race_probe``
    episodes of candidate ``k``'s deterministic policy, its ``search.result()`` bound to
    ``models[k]``, on seeded episodes of the stream :data:`~wlps.training.evaluation.PROBE_STREAM`
    and the run's seed (the same episodes for every candidate, none of the evaluation's), on an
    env of its own (``make()``, made at the first call; default: ``cfg.env`` by its id)."""

    def __init__(self, cfg, models, make=None):
        self.cfg, self.models, self.episodes = cfg, models, int(_option(cfg, "race_probe"))
        self._make = make or (lambda: make_env(registered_id(cfg.env), **cfg.env_kwargs))
        self._env = None

    def __call__(self, k: int, search):
        if self._env is None:
            self._env = self._make()
        policy = self.models[k].bind(np.asarray(search.result().params, dtype=float))
        ev = evaluate(policy, self._env, self.episodes, self.cfg.seed, stream=PROBE_STREAM)
        return ev.returns, ev.steps

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


def _probe(cfg, models, make=None):
    """The deadline probe of a race of ``models`` (None unless ``race_probe`` > 0)."""
    return _DeadlineProbe(cfg, models, make) if cfg.criterion == "race" and _option(cfg, "race_probe") else None


class _Delegate:
    """A search seen through another object: every call goes to ``search``; a subclass changes
    one of them."""

    def __init__(self, search):
        self.search = search

    @property
    def done(self) -> bool:
        return self.search.done

    @property
    def stop_reason(self):
        return self.search.stop_reason

    def ask(self):
        return self.search.ask()

    def tell(self, batch):
        return self.search.tell(batch)

    def stop_diverged(self, why: str) -> None:
        self.search.stop_diverged(why)

    def result(self):
        return self.search.result()


class _Until(_Delegate):
    """``search`` as :func:`~wlps.search.driver.drive` sees it when it should stop once it has
    taken ``batches`` batches (its ``batches`` count) or stopped on its own."""

    def __init__(self, search, batches: int):
        super().__init__(search)
        self.batches = int(batches)

    @property
    def done(self) -> bool:
        return self.search.done or self.search.batches >= self.batches


class TrainingRun:
    """The live state of one WLPS run: :func:`train` in pieces.

    Building it samples the first batch (the zero policy's; or ``start``'s), builds the
    candidates on its states and the :class:`~wlps.search.race.Race` of their searches, and
    tells the race that batch. :meth:`advance` drives the race with
    :func:`~wlps.search.driver.drive` until it has taken a number of batches in all (the first
    included) or stopped; :meth:`result` reads what it has found; :meth:`close` closes its envs.
    :func:`train` is ``TrainingRun(cfg)``, ``advance(cfg.iterations)``, ``close()`` and
    ``result(evaluation=True)``; advancing in several calls gives bit for bit the run of one call
    (the same race and samplers, driven by the same loop, the pauses between calls aside).

    Both explorations run here. In action space (``exploration="action"``) each candidate is a
    :class:`~wlps.search.selecting.SelectingWLPS` (with ``criterion`` "ic" or "wll", one
    over every model). In parameter space (``exploration="parameter"``) each candidate is a
    :class:`~wlps.search.parameter.ParameterWLPS` over its controller's parameters, sampling
    ``n_envs`` episodes of the task's time limit per batch, one controller each, on fresh
    episodes; the first batch (the zero policy's, with action noise) fits the features and
    counts in the budget but is not learned from (a search over controllers did not draw it).

    Parameters
    ----------
    cfg : GymRunConfig
        A WLPS config (no ``baseline``).
    env : gymnasium.Env or gymnasium.vector.VectorEnv, optional
        Read the spaces from it (:func:`check_task`) instead of making ``cfg.env``.
    make_envs : callable, optional
        ``make_envs(k)``: the vector env of sampler stream ``k`` (default: ``cfg.n_envs`` copies
        of ``cfg.env`` made with ``cfg.env_kwargs``, :func:`~wlps.rollout.make_vector_env`).
    max_batches : int >= 1, optional
        The planned length (default ``cfg.iterations``): the race and its searches stop there,
        and the schedules that depend on it are planned over it (ProximalWLPS's averaging start
        and ``kl_end`` decay, the race's confidence bounds and deadline).
    start : tuple (model, params, name), optional
        Start from this policy instead of the zero policy: it is the one candidate. In action
        space the first batch is drawn with it (with its exploration noise) and learned from; in
        parameter space the first batch is its controller's episodes, and the search
        distribution starts at its parameters.
    stream : tuple of int
        Words put after ``cfg.seed`` in every random stream: ``()`` gives :func:`train`'s
        (action space: ``default_rng(cfg.seed)`` for sampler stream 0, ``default_rng([cfg.seed,
        k])`` for stream ``k``; parameter space: ``default_rng([cfg.seed, 2, k])`` for stream
        ``k >= 1``, and candidate ``k``'s controllers from ``default_rng([cfg.seed, 1])`` for
        ``k = 0``, else ``default_rng([cfg.seed, 1, k])``).
    progress : callable, optional
        ``progress(k)`` after the first batch and after every round (``k`` its batches).
    make_probe_env : callable, optional
        ``make_probe_env()``: the env of the race's deadline probe (option ``race_probe``;
        default: ``cfg.env`` made by its id), made only if the probe runs.
    horizon : int, optional
        Parameter space: the time limit of the episodes of ``env`` (default: ``cfg.env``'s id's),
        which ``cfg.samples = cfg.n_envs * horizon`` must hold.
    """

    @_single_blas
    def __init__(self, cfg: GymRunConfig, *, env=None, make_envs=None, max_batches=None, start=None,
                 stream=(), progress=None, make_probe_env=None, horizon=None):
        from ..rollout import VectorEnvSampler, make_vector_env
        from ..search.race import Race

        if cfg.baseline is not None:
            raise ParameterError("a TrainingRun trains WLPS; drop baseline (train() runs the baselines).")
        kind, obs, act = check_task(cfg, env, horizon)
        self.cfg, self.kind, self.observation_space, self.action_space = cfg, kind, obs, act
        self.parameter = param = cfg.exploration == "parameter"
        t0 = time.perf_counter()
        if make_envs is None:
            env_id = registered_id(cfg.env)
            make_envs = lambda k: make_vector_env(env_id, cfg.n_envs, **cfg.env_kwargs)  # noqa: E731
        stream = tuple(int(w) for w in stream)
        rng = lambda *k: np.random.default_rng([cfg.seed, *stream, *k] if stream or k else cfg.seed)  # noqa: E731
        if start is None:
            first_model = _zero_model(cfg, kind, obs, act)
            first_policy = first_model.bind(first_model.initial_params())   # = ask() of every candidate at 0
        else:
            first_model, first_policy = start[0], start[0].bind(start[1])
        models = None  # the candidates, once the first batch has fitted them

        def sampler_of(k):
            if param:  # candidate k's controllers, no action noise, each segment a fresh episode
                return VectorEnvSampler(make_envs(k), models[k], cfg.samples, rng(2, k), action_noise=False,
                                        episodic=True)
            return VectorEnvSampler(make_envs(k), first_model, cfg.samples, rng(k))

        # parameter space: the zero policy's batch explores by action noise (a start's controller does not)
        sampler = VectorEnvSampler(make_envs(0), first_model, cfg.samples, rng(),
                                   **({"action_noise": start is None, "episodic": True} if param else {}))
        self._pool = pool = _SamplerPool(sampler, sampler_of)
        try:
            batch = sampler(first_policy)
            if batch is None:
                raise ParameterError(f"env: {cfg.env} diverged on the first batch of the "
                                     f"{'zero' if start is None else 'starting'} policy.")
            first = batch.X.copy()
            if start is None:
                names, models = candidate_models(cfg, first, kind, act)
            else:
                names, models = (start[2],), (start[0],)
            racing = cfg.criterion == "race"
            planned = cfg.iterations if max_batches is None else max_batches
            if param:
                models = controller_models(models)
                sampler.action_noise, sampler.model = False, models[0]
                searches = [_NotShared(self._parameter_search(m, k, planned, stream, start))
                            for k, m in enumerate(models)]
                names_raced, sizes = names, [m.n_params for m in models]
            else:
                searches, names_raced, sizes = self._action_searches(models, names, first, planned, start, racing)
            self._probe = _probe(cfg, models, make_probe_env) if racing else None
            self.race = Race(searches, max_batches=planned, names=names_raced, sizes=sizes, probe=self._probe,
                             **_race_settings(cfg))
            self.race.tell_shared(batch)
        except BaseException:
            pool.close()
            raise
        self.names, self.models, self.first_states, self.racing = names, models, first, racing
        self._first_steps = batch.env_steps
        if progress is not None:
            progress(1)
        self.wall_s = time.perf_counter() - t0

    def _action_searches(self, models, names, first, planned, start, racing):
        """Action space: one single-model SelectingWLPS per candidate when racing, else one over
        every model; ``(searches, race names, sizes)``."""
        from ..search.selecting import SelectingWLPS

        cfg = self.cfg

        def search(ms, nm):
            p0 = ms[0].initial_params() if start is None else np.asarray(start[1], dtype=float)
            return SelectingWLPS(ms, p0, weighting=_weighting(cfg), beta=cfg.beta,
                                 criterion="ic" if racing else cfg.criterion, learner=_learner(cfg, first),
                                 select_every=_option(cfg, "select_every"), names=nm, max_iter=planned)

        if racing:
            return ([search([m], [nm]) for nm, m in zip(names, models)], names, [m.n_params for m in models])
        return [search(models, names)], ("+".join(names),), None

    def _parameter_search(self, model, k, planned, stream, start):
        """Parameter space: candidate ``k``'s :class:`~wlps.search.parameter.ParameterWLPS`."""
        from ..search.parameter import ParameterWLPS

        cfg = self.cfg
        words = [cfg.seed, *stream, 1] + ([k] if k else [])
        return ParameterWLPS(model, None if start is None else np.asarray(start[1], dtype=float),
                             episodes=cfg.n_envs, rng=np.random.default_rng(words),
                             variance=_option(cfg, "param_variance"),
                             variance_floor=_option(cfg, "param_variance_floor"), learner=cfg.learner,
                             weighting=_weighting(cfg) if cfg.learner == "paper" else None, beta=cfg.beta,
                             kl=_option(cfg, "kl") or None,
                             kl_end=_option(cfg, "kl_end") or None,  # the config refuses it without kl
                             kappa=_option(cfg, "kappa"), average_from=_option(cfg, "average_from"),
                             mirrored=_option(cfg, "param_mirrored"), max_iter=max(planned - 1, 1))

    @property
    def batches(self) -> int:
        """Batches taken so far, every candidate's counted (the first batch once)."""
        return self.race.batches

    @property
    def done(self) -> bool:
        """Whether the race has stopped (at its planned length, or a failure)."""
        return self.race.done

    @property
    def env_steps(self) -> int:
        """Every env step of every sampler stream so far, and of the deadline probe."""
        return self._pool.env_steps + self.race.probe_steps

    @_single_blas
    def advance(self, batches: int, progress=None) -> "TrainingRun":
        """Drive the race until it has taken ``batches`` batches in all or stopped (a round is
        never split: a race of ``K`` candidates may end up to ``K - 1`` batches past)."""
        from ..search.driver import drive

        t0 = time.perf_counter()
        drive(_Until(self.race, batches), self._pool, progress)
        self.wall_s += time.perf_counter() - t0
        return self

    def close(self) -> None:
        """Close the envs of every sampler stream and of the probe (the race's state stays readable)."""
        self._pool.close()
        if self._probe is not None:
            self._probe.close()

    def result(self, *, evaluation: bool = False) -> GymRunResult:
        """What the run has found so far, as a :class:`GymRunResult` (``evaluation`` None unless
        asked for: then :func:`evaluate` of the reported policy on ``cfg.env``, with
        ``cfg.eval_episodes``, ``cfg.eval_seed`` and ``cfg.stochastic``)."""
        cfg, race, models = self.cfg, self.race, self.models
        rec = race.record()
        res = race.result()
        k = race.winner
        # one row per round: the steps of the run so far, the leader's batch return and its model
        steps = self._first_steps + rec.steps.sum(axis=1)
        steps[-1] = self.env_steps  # a candidate whose sampling diverged took steps no batch reports
        returns = rec.batch_return[np.arange(rec.leader.size), rec.leader]
        if self.racing or self.parameter:  # a parameter-space run not raced is a race of one
            model_index, winners = k, rec.leader.copy()
        else:
            model_index, winners = int(res.model_index), np.asarray(res.winners[:rec.leader.size], dtype=np.int64)
        params = np.asarray(res.params, dtype=float)
        best = race.best_iterate() if _option(cfg, "report") == "best" and not self.parameter else None
        if best is not None:  # the iterate whose batch returned most, in whichever model drew it
            model_index = next(i for i, m in enumerate(models) if m is best[1].model)
            params = np.asarray(best[1].params, dtype=float)
        model = models[model_index]
        ev = None
        if evaluation:
            ev = _evaluate(cfg, model.bind(params))
        return GymRunResult(cfg, self.names, tuple(m.n_params for m in models), int(model_index), model,
                            params, returns, winners, steps.astype(np.int64), self.first_states,
                            race.stop_reason or res.stop_reason, ev, self.wall_s,
                            race=rec if self.racing else None)


@_single_blas
def train(cfg: GymRunConfig, progress=None) -> GymRunResult:
    """Train on ``cfg.env`` and evaluate the final policy (module docstring).

    The search is a :class:`~wlps.search.race.Race` driven by
    :func:`~wlps.search.driver.drive`: with ``criterion="race"`` one candidate per model (a
    single-model :class:`~wlps.search.selecting.SelectingWLPS` with the run's learner, each
    on its own sampler stream after the shared zero-policy batch), otherwise one candidate,
    the :class:`~wlps.search.selecting.SelectingWLPS` over every model with the IC or WLL
    (Algorithm 2, reading (a)); in parameter space (``exploration="parameter"``) one
    :class:`~wlps.search.parameter.ParameterWLPS` per candidate (:func:`train_parameter`). It
    runs as one :class:`TrainingRun`, advanced to ``cfg.iterations`` batches in one go.

    ``progress(k)`` is called after every round with its number of batches. Bit-identical for
    a given ``cfg``: stream 0 draws from ``default_rng(cfg.seed)``, stream ``k`` from
    ``default_rng([cfg.seed, k])``, the features' draws are seeded by ``cfg.seed`` and the
    evaluation episodes by ``cfg.eval_seed``. BLAS runs on one thread meanwhile
    (:func:`_single_blas`).
    """
    if cfg.baseline is not None:
        return train_baseline(cfg, progress)
    run = TrainingRun(cfg, progress=progress)
    try:
        run.advance(cfg.iterations, progress)
    finally:
        run.close()
    return run.result(evaluation=True)


@_single_blas
def train_baseline(cfg: GymRunConfig, progress=None) -> GymRunResult:
    """A method of ``wlps bench learning`` (:data:`~wlps.search.baselines.registry.METHODS`) on
    ``cfg.env`` through the driver: the same zero-policy first batch, the first candidate of
    ``cfg.features`` fitted on it (a baseline optimises one model, so there is no selection),
    the method's registered per-trial form and tuned hyper-parameters (``tuned(M, H)``, chosen
    on the LQG benchmark), the same step accounting and evaluation.

    The zero-policy batch is the first of the ``iterations`` (it fits the features); the method
    then runs ``iterations - 1`` ask/tell iterations, so the budget is that of :func:`train`.
    Episodic methods (PGPE, PoWER, CMA-ES, ...) act with one parameter vector per episode: the
    iteration's ``samples`` become ``M = samples // H`` sub-environments of ``H`` steps each
    (``H`` the env's time limit), one table row each, each starting at a fresh episode
    (``VectorEnvSampler(episodic=True)``; PGPE's and CMA-ES's return of a row stops at its
    first episode end); the others sample like :func:`train`. A softmax task (Discrete actions)
    takes only a method registered with ``discrete=True`` (ARS).
    """
    from ..search.baselines.registry import METHODS, Settings

    method = METHODS[cfg.baseline]
    kind, obs, act = check_task(cfg)
    if kind != "gaussian" and not method.discrete:
        ok = ", ".join(n for n, m in METHODS.items() if m.discrete)
        raise ParameterError(f"baseline: {cfg.baseline} acts with Gaussian policies only; {cfg.env} has {act}. "
                             f"Use a baseline for discrete actions ({ok}) or drop --baseline.")
    H = episode_length(cfg.env, cfg.env_kwargs) if method.episodic else cfg.samples // cfg.n_envs
    M = cfg.samples // H if method.episodic else cfg.n_envs
    if M < 2:
        raise ParameterError(f"samples must hold at least 2 episodes of {H} steps for the episodic "
                             f"baseline {cfg.baseline!r}; use samples >= {2 * H}.")
    settings = Settings(beta=cfg.beta, episode_length=H, n_iter=max(cfg.iterations - 1, 1),
                        hyper=method.tuned(M, H))

    def make_search(model):
        search = method.per_trial(model, model.initial_params(), np.random.default_rng([cfg.seed, 1]), settings)
        rows = np.shape(search.ask())  # a table is drawn once per iteration: asking now changes no draw
        if len(rows) == 2 and rows[0] != M:  # symmetric pairs (ARS, PGPE) need an even M
            raise ParameterError(f"samples: {cfg.baseline} acts with {rows[0]} parameter vectors per iteration, one "
                                 f"episode of {H} steps each, but samples // {H} = {M} sub-environments; use "
                                 f"samples = {rows[0] * H} or {(rows[0] + 2) * H}.")
        return search

    return _train_one_model(cfg, kind, obs, act, M, H, method.action_noise, make_search, progress,
                            episodic=method.episodic)


@_single_blas
def train_parameter(cfg: GymRunConfig, progress=None) -> GymRunResult:
    """``exploration="parameter"``: :class:`~wlps.search.parameter.ParameterWLPS` on ``cfg.env``.

    Our variant (the paper explores in action space): the search distribution over the
    controller's parameters is refitted by WLPS (``learner``: the weighted MLE of eq. 7 on the
    episode returns, weighted by ``options["weighting"]``, or the proximal step with the KL
    target ``kl``). Each iteration's ``samples`` are ``M = n_envs`` segments of the env's time
    limit ``H`` (:func:`check_task` checks ``samples = n_envs H``), each starting at a fresh
    episode (``VectorEnvSampler(episodic=True)``) and acting with the mean action of its own
    controller, scored on the mean return of the whole episodes it played in the segment
    (:meth:`~wlps.search.parameter.ParameterWLPS.tell`: the first, and each later one that
    ends inside the segment; a last episode cut off by the segment is taken and counted, not
    used). The first iteration is a zero-policy batch as in :func:`train` (with action noise of
    variance ``options["variance"]``; its states fit the features); the search then runs
    ``iterations - 1`` iterations. One model with ``criterion`` "ic" (``features`` names one
    candidate); with ``criterion="race"`` a race of one such search per candidate, each on its
    own episodes. Both are a :class:`TrainingRun` (a race of one candidate is the one-model
    run), so :func:`train` of this config and :class:`~wlps.Agent` on it give the same run.
    """
    return train(cfg, progress)


class _NotShared(_Delegate):
    """A parameter-space search as a race candidate: the race's shared first batch (the zero
    policy's, drawn with action noise) fitted the features and counts in the budget, as the
    first iteration of a one-model run does, but a search over controllers does not learn from
    it; every later batch is the search's own."""

    def __init__(self, search):
        super().__init__(search)
        self._shared = False

    def tell(self, batch):
        if not self._shared:
            self._shared = True
            return None
        return self.search.tell(batch)


def _train_one_model(cfg, kind, obs, act, M, H, action_noise, make_search, progress, *,
                     episodic=False) -> GymRunResult:
    """The loop of :func:`train_baseline`: one search on one model.

    ``M`` sub-environments of ``H`` steps per iteration, with ``action_noise`` or not (each
    starting at a fresh episode if ``episodic``: :class:`~wlps.rollout.VectorEnvSampler`); the
    first batch is the zero policy's (with ``action_noise``: at the variance option), whose
    states fit the first candidate of
    ``cfg.features``; ``make_search(model)`` then builds the search on that model (a learned
    variance switched off: such a search explores by its own rule) and samples its own
    batches, each ``ask()`` a vector or a table ``(M, P)`` of one per sub-environment.
    """
    from ..rollout import VectorEnvSampler, make_vector_env
    from ..search.driver import drive

    t0 = time.perf_counter()
    envs = make_vector_env(registered_id(cfg.env), M, **cfg.env_kwargs)
    rng = np.random.default_rng(cfg.seed)
    try:
        zero = _zero_model(cfg, kind, obs, act)
        sampler = VectorEnvSampler(envs, zero, M * H, rng, action_noise=action_noise, episodic=episodic)
        batch = sampler(zero.bind(zero.initial_params()))
        if batch is None:
            raise ParameterError(f"env: {cfg.env} diverged on the first batch of the zero policy.")
        first = batch.X.copy()
        names, models = candidate_models(cfg, first, kind, act)
        model = controller_models(models[:1])[0]
        search = make_search(model)
        sampler.model = model
        # the zero-policy batch fitted the features and counts as the first iteration's budget
        returns = [float(np.mean(sampler.episode_returns)) if sampler.episode_returns else math.nan]
        steps = [sampler.env_steps]
        if progress is not None:
            progress(1)

        def sample(request):  # the sampler, recording each batch's returns and the steps so far
            batch = sampler(request)
            if batch is not None:
                returns.append(float(np.mean(sampler.episode_returns)) if sampler.episode_returns else math.nan)
                steps.append(sampler.env_steps)
            return batch

        if cfg.iterations > 1:
            drive(search, sample, progress)
    finally:
        envs.close()
    wall = time.perf_counter() - t0
    res = search.result()
    ev = _evaluate(cfg, model.bind(res.params))
    return GymRunResult(cfg, names[:1], (model.n_params,), 0, model, np.asarray(res.params, dtype=float),
                        np.array(returns), np.zeros(len(returns), dtype=np.int64),
                        np.array(steps, dtype=np.int64), first, res.stop_reason, ev, wall)
