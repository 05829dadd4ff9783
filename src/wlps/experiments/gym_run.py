r"""The Gymnasium driver of ``wlps run`` / ``wlps eval``: WLPS with model selection on any task.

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

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._validation import Interval, OneOf, ParameterError, ParameterTypeError, check, check_kwargs
from .gym_defaults import GENERIC, defaults_for

__all__ = ["GymRunConfig", "GymRunResult", "Evaluation", "SweepConfig", "OPTIONS", "train",
           "evaluate", "candidate_models", "check_task", "policy_to_dict", "policy_from_dict",
           "save_policy", "load_policy", "run_record", "gym_trials", "result_from_arrays",
           "summary_table", "parse_seeds", "train_baseline", "train_parameter", "method_label", "random_evaluation", "episode_length"]

class _FeatureSpec:
    """The constraint of an option naming one feature family and size, e.g. ``poly:3`` ("": none)."""

    def accepts(self, value) -> bool:
        if value == "":
            return True
        if not isinstance(value, str) or "," in value:
            return False
        try:
            _check_features(value)
        except ParameterError:
            return False
        return True

    def describe(self) -> str:
        return "one family:size such as 'poly:3' (or '' for the polynomial of value_order)"


#: Learner options: name -> (constraint, default, what it sets).
OPTIONS = {
    "weighting": (OneOf(("rank", "exp", "shift", "discounted")), "rank",
                  "weights that fit and score the candidates: RankReturns, ExponentialReturns, "
                  "ShiftedReturns or the paper's DiscountedReturns (c = 0, positive rewards only)"),
    "ess_target": (Interval(0.0, 1.0, closed="right"), 0.5,
                   "with weighting 'exp': the ESS fraction the temperature is set to"),
    "select_every": (Interval(1, None, integer=True), 1, "choose the model every K iterations"),
    "variance": (Interval(0.0, None, closed="neither"), 1.0, "Gaussian action variance (its start if learned)"),
    "learn_variance": (OneOf((False, True)), False, "learn the Gaussian variance"),
    "kappa": (Interval(0.0, None, closed="neither"), 3.5, "recommended: proximal strength"),
    "lam": (Interval(0.0, 1.0), 0.9, "recommended: GAE parameter of the advantages"),
    "average_from": (Interval(0.0, 1.0), 0.1, "recommended: average the iterates from this fraction on"),
    "value_order": (Interval(0, 4, integer=True), 2, "recommended: degree of the value fit"),
    "horizon_terms": (OneOf((False, True)), True, "recommended: value features of the time to a truncation"),
    "kl": (Interval(0.0, None), 0.0,
           "recommended: the mean KL of each step, a trust-region strength (0: the kappa rule)"),
    "value_features": (_FeatureSpec(), "",
                       "recommended: fit the value on this feature family (e.g. poly:3), not value_order"),
    "variance_floor": (Interval(0.0, None, closed="neither"), 1e-6, "lower bound of a learned Gaussian variance"),
    "kl_end": (Interval(0.0, None), 0.0,
               "recommended, with kl: the KL target of the last iteration, geometric from kl (0: kl throughout)"),
    "param_variance": (Interval(0.0, None, closed="neither"), 0.01,
                       "exploration 'parameter': the search distribution's initial variance of every parameter"),
    "param_variance_floor": (Interval(0.0, None, closed="neither"), 1e-4,
                             "exploration 'parameter': lower bound of the search distribution's variances"),
    "param_mirrored": (OneOf((False, True)), False,
                       "exploration 'parameter': draw the controllers in antithetic pairs mu +- s eps (n_envs even)"),
}

#: The stream of the evaluation episodes (apart from any training stream).
_EVAL_STREAM = 0x6576616C


def _option(cfg, name):
    return cfg.options.get(name, OPTIONS[name][1])


def _refuse_unused_options(cfg, given) -> None:
    """A ParameterError for an option the user gave that ``cfg``'s exploration and learner never
    read (a task's own defaults may carry options of its default mode, and are not checked)."""
    param = cfg.exploration == "parameter"
    for key in given:
        if key.startswith("param_") and not param:
            why = "it sets the parameter-space search; add --exploration parameter"
        elif (cfg.baseline is None and cfg.learner == "paper"
              and key in ("kappa", "kl", "kl_end", "average_from", "lam", "value_order", "value_features",
                          "horizon_terms")):
            why = "it sets the recommended learner, and the paper's refits by the weighted MLE alone; " \
                  "add --learner recommended"
        elif key == "ess_target" and _option(cfg, "weighting") != "exp":
            why = "it sets the temperature of weighting=exp; add --option weighting=exp"
        elif param and cfg.learner == "recommended" and key in ("weighting", "ess_target"):
            why = ("the parameter-space recommended learner weighs by the returns minus their mean; "
                   "use --learner paper to choose the weighting")
        elif param and key in ("select_every", "value_order", "value_features", "horizon_terms", "lam",
                               "learn_variance", "variance_floor"):
            why = ("a parameter-space run searches one model with a constant-state value and no action "
                   "noise after its first batch; use the param_ options")
        else:
            continue
        raise ParameterError(f"option {key}: unused here, since {why}.")


@dataclass(frozen=True)
class GymRunConfig:
    """Everything a ``wlps run`` depends on (recorded in run.json).

    ``policy="auto"`` takes softmax for a Discrete action space and Gaussian for a Box one.
    ``samples`` is the number of env steps per iteration (a multiple of ``n_envs``);
    ``eval_episodes`` seeded episodes of ``eval_seed`` score the final policy with its
    deterministic action (``stochastic=False``: the mean, or the most probable action).
    ``baseline`` (a name of :data:`~wlps.search.baselines.registry.METHODS`) trains that method
    instead of WLPS, through the same sampling, budget and evaluation (:func:`train_baseline`).
    """

    env: str
    # a field that a task's entry also sets defaults to the generic entry's value (one source)
    policy: str = GENERIC.policy
    features: str = GENERIC.features
    criterion: str = GENERIC.criterion
    learner: str = GENERIC.learner
    iterations: int = GENERIC.iterations
    samples: int = GENERIC.samples
    seed: int = 0
    beta: float = GENERIC.beta
    n_envs: int = GENERIC.n_envs
    options: dict = field(default_factory=dict)
    eval_episodes: int = 100
    eval_seed: int = 0
    stochastic: bool = False
    baseline: str | None = None
    exploration: str = GENERIC.exploration

    def __post_init__(self):
        if not isinstance(self.env, str) or not self.env:
            raise ParameterTypeError(f"env must be a Gymnasium id such as 'CartPole-v1'; got {self.env!r}.")
        check("policy", self.policy, OneOf(("auto", "gaussian", "softmax")))
        check("criterion", self.criterion, OneOf(("ic", "wll")))
        check("learner", self.learner, OneOf(("paper", "recommended")))
        check("exploration", self.exploration, OneOf(("action", "parameter")))
        check("iterations", self.iterations, Interval(1, None, integer=True))
        check("samples", self.samples, Interval(2, None, integer=True))
        check("seed", self.seed, Interval(0, None, integer=True))
        if self.exploration == "parameter":  # the discount of each episode's return: 1 is undiscounted
            check("beta", self.beta, Interval(0.0, 1.0), "Use 0 <= beta <= 1 (1: undiscounted returns).")
        else:
            check("beta", self.beta, Interval(0.0, 1.0, closed="left"), "Use 0 <= beta < 1 (paper: 0.99).")
        check("n_envs", self.n_envs, Interval(1, None, integer=True))
        check("eval_episodes", self.eval_episodes, Interval(1, None, integer=True))
        check("eval_seed", self.eval_seed, Interval(0, None, integer=True))
        if self.samples % self.n_envs:
            raise ParameterError(f"samples must be a multiple of n_envs = {self.n_envs}; got {self.samples}.")
        check_kwargs("options", dict(self.options), list(OPTIONS))
        for k, v in self.options.items():
            check(k, v, OPTIONS[k][0])
        if _option(self, "kl_end") and not _option(self, "kl"):
            raise ParameterError("option kl_end needs a kl target to decrease from; add kl=0.02 (say) "
                                 "or drop kl_end.")
        from ..policies.linear_gaussian import check_variance_start  # before any env is made

        for start, floor in (("param_variance", "param_variance_floor"), ("variance", "variance_floor")):
            if floor == "variance_floor" and not _option(self, "learn_variance"):
                continue  # a fixed variance has no floor
            check_variance_start(_option(self, start), _option(self, floor), start, floor, prefix="option ")
        n_candidates = _check_features(self.features)
        if self.exploration == "parameter":
            if self.baseline is not None:
                raise ParameterError("exploration: a baseline explores by its own rule; drop --baseline or "
                                     "--exploration parameter.")
            if n_candidates > 1:
                raise ParameterError(f"features: a parameter-space run searches one model (candidates of other "
                                     f"sizes have search distributions on other spaces, so the IC cannot "
                                     f"compare them); name one family:size such as --features poly:1, "
                                     f"not {self.features!r}.")
            if _option(self, "param_mirrored") and self.n_envs % 2:
                raise ParameterError(f"n_envs: mirrored controllers come in pairs, one per sub-environment, so "
                                     f"n_envs must be even; got {self.n_envs}. Use --n-envs {self.n_envs + 1} "
                                     f"or --option param_mirrored=false.")
        if self.baseline is not None:
            from ..search.baselines.registry import METHODS

            check("baseline", self.baseline, OneOf(tuple(METHODS)),
                  "Use a method of wlps bench learning, e.g. pgpe.")
        object.__setattr__(self, "options", dict(self.options))

    @classmethod
    def for_task(cls, env: str, **given) -> "GymRunConfig":
        """The config of ``env``: its :data:`~wlps.experiments.gym_defaults.TASK_DEFAULTS` entry,
        then every field of ``given`` that is not None (``options`` update the entry's). A
        ``baseline`` explores by its own rule: it runs with ``exploration="action"`` unless
        ``exploration`` is given (and then refused if it is "parameter")."""
        d = defaults_for(env)
        # every setting of the entry that is a config field (not its provenance: tuning_seeds,
        # note), derived rather than listed, so a new TaskDefaults field cannot be dropped here
        ours = {f.name for f in dataclasses.fields(cls)}
        base = {f.name: getattr(d, f.name) for f in dataclasses.fields(d) if f.name in ours}
        base["options"] = dict(d.options)
        opts = given.pop("options", None) or {}
        if given.get("baseline") is not None and given.get("exploration") is None:
            base["exploration"] = "action"  # a baseline explores by its own rule, not by the task's
        base.update({k: v for k, v in given.items() if v is not None})
        base["options"] = {**base["options"], **opts}
        cfg = cls(env=env, **base)
        _refuse_unused_options(cfg, opts)
        return cfg

    def with_seed(self, seed: int) -> "GymRunConfig":
        return dataclasses.replace(self, seed=int(seed))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GymRunConfig":
        return cls(**d)


def _check_features(spec: str) -> int:
    """Parse ``spec`` as :func:`feature_families` would, on stand-in states, before any work;
    return its number of candidates."""
    from ..features.maps import feature_families

    if not isinstance(spec, str):
        raise ParameterTypeError(f"features must be a spec string such as 'poly:1-3,rbf:10-50'; got {spec!r}.")
    try:
        return len(feature_families(spec, np.random.default_rng(0).standard_normal((8, 2)), 0))
    except ParameterError as e:
        raise type(e)(f"features: {e} (spec {spec!r})") from None


# ------------------------------------------------------------------------ the task
def check_task(cfg: GymRunConfig):
    """Raise a one-line typed error if ``cfg.env`` is not a Gymnasium id wlps can act in.

    Returns ``(kind, observation_space, action_space)`` with ``kind`` "softmax" or "gaussian".
    Builds one env to read its spaces (no step is taken).
    """
    import gymnasium as gym
    from gymnasium import spaces

    from ..envs import register_envs
    from ..envs.spaces import check_action_space, check_observation_space

    register_envs()
    try:
        gym.spec(cfg.env)
    except gym.error.Error as e:
        raise ParameterError(f"env: unknown Gymnasium id {cfg.env!r} ({' '.join(str(e).split())}). "
                             "Use a registered id such as 'CartPole-v1'.") from None
    env = gym.make(cfg.env)
    try:
        obs, act = env.observation_space, env.action_space
    finally:
        env.close()
    check_observation_space(obs, "env")
    kind = cfg.policy
    if kind == "auto":
        kind = "softmax" if isinstance(act, spaces.Discrete) else "gaussian"
    check_action_space(act, gaussian=kind == "gaussian", where="env")
    if cfg.exploration == "parameter":  # one controller per sub-environment, one episode each
        H = episode_length(cfg.env)
        if cfg.n_envs < 2 or cfg.samples != cfg.n_envs * H:
            M = max(2, cfg.samples // H)
            fix = (f"--samples {cfg.n_envs * H} for --n-envs {cfg.n_envs}, or " if cfg.n_envs >= 2 else "") + \
                f"--n-envs {M} --samples {M * H}"
            raise ParameterError(f"samples: a parameter-space run takes one episode of {cfg.env}'s {H} steps "
                                 f"per sub-environment and per iteration, so samples = n_envs x {H}; got "
                                 f"samples {cfg.samples} with n_envs {cfg.n_envs}. Use e.g. {fix}.")
    return kind, obs, act


def _zero_model(kind, obs, act, variance=None):
    """The zero policy of the first batch, on raw features: uniform actions, or mean-0 actions
    with the candidates' ``variance`` (the same draws as their ``ask()`` at zero parameters)."""
    from ..features.maps import Identity
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    d_x = int(np.prod(obs.shape))
    if kind == "softmax":
        return SoftmaxPolicy(Identity(d_x=d_x), int(act.n))
    return LinearGaussianPolicy(Identity(d_x=d_x), variance=variance, d_u=int(np.prod(act.shape)))


def candidate_models(cfg: GymRunConfig, X, kind: str, act, *, keep_all: bool = False) -> tuple:
    """``(names, models)``: one policy model per feature family and size of ``cfg.features``,
    the features fitted on the states ``X`` with the run's seed (without the columns that are
    linearly dependent on ``X``, unless ``keep_all``: :func:`~wlps.features.feature_families`)."""
    from ..features.maps import feature_families
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    fams = feature_families(cfg.features, X, cfg.seed, **({"rtol": None} if keep_all else {}))
    if kind == "softmax":
        models = [SoftmaxPolicy(f, int(act.n)) for _, f in fams]
    else:
        models = [LinearGaussianPolicy(f, variance=_option(cfg, "variance"),
                                       learn_variance=_option(cfg, "learn_variance"),
                                       variance_floor=_option(cfg, "variance_floor"),
                                       d_u=int(np.prod(act.shape))) for _, f in fams]
    return tuple(nm for nm, _ in fams), tuple(models)


def _weighting(cfg):
    from ..search.weightings import DiscountedReturns, ExponentialReturns, RankReturns, ShiftedReturns

    kind = _option(cfg, "weighting")
    if kind == "exp":
        return ExponentialReturns(cfg.beta, rule="ess", target=_option(cfg, "ess_target"))
    return {"rank": RankReturns, "shift": ShiftedReturns, "discounted": DiscountedReturns}[kind](cfg.beta)


def _learner(cfg, X=None):
    if cfg.learner == "paper":
        return None
    from ..features.maps import feature_families
    from ..search.proximal import ProximalWLPS
    from ..search.weightings import Advantages

    spec = _option(cfg, "value_features")
    vmap = feature_families(spec, X, cfg.seed)[0][1] if spec else None
    adv = Advantages(cfg.beta, _option(cfg, "lam"), value_order=_option(cfg, "value_order"),
                     horizon_terms=_option(cfg, "horizon_terms"), value_map=vmap)
    return functools.partial(ProximalWLPS, weighting=adv, kappa=_option(cfg, "kappa"),
                             average_from=_option(cfg, "average_from"), kl=_option(cfg, "kl") or None,
                             kl_end=_option(cfg, "kl_end") or None)


# ------------------------------------------------------------------------ evaluation
@dataclass(frozen=True)
class Evaluation:
    """Undiscounted returns of seeded evaluation episodes, and the env steps they took."""

    returns: np.ndarray
    steps: int
    seed: int
    stochastic: bool

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns, ddof=1)) if self.returns.size > 1 else 0.0

    def to_dict(self) -> dict:
        return {"mean_return": self.mean, "std_return": self.std, "episodes": int(self.returns.size),
                "se_return": self.std / math.sqrt(self.returns.size), "steps": self.steps,
                "seed": self.seed, "stochastic": self.stochastic, "returns": self.returns.tolist()}


def evaluate(policy, env_id: str, episodes: int = 100, seed: int = 0, *, stochastic: bool = False,
             max_steps: int | None = None) -> Evaluation:
    """Run ``episodes`` seeded episodes of ``policy`` (a bound model) on ``env_id``.

    Episode ``k`` starts from ``reset(seed=s_k)``, ``s_k`` the k-th word of
    ``SeedSequence([EVAL, seed])``: the same episodes for every policy and every call.
    Deterministic by default (the mean action of a Gaussian policy, the most probable action of
    a softmax one); ``stochastic=True`` samples the policy from ``default_rng([EVAL, seed, 1])``.
    A Box action is clipped to the action space's finite bounds before ``env.step``, as the
    training samplers do (:func:`~wlps.rollout.action_clip`). An episode ends at the env's own
    termination or truncation (its ``TimeLimit``), or after ``max_steps`` if given.
    """
    import gymnasium as gym

    from ..envs import register_envs
    from ..rollout import action_clip

    check("episodes", episodes, Interval(1, None, integer=True))
    check("seed", seed, Interval(0, None, integer=True))
    register_envs()
    env = gym.make(env_id)
    seeds = np.random.SeedSequence([_EVAL_STREAM, seed]).generate_state(episodes)
    rng = np.random.default_rng([_EVAL_STREAM, seed, 1])
    model, p = policy.model, policy.params
    if stochastic:
        act = lambda x: model.sample(p, x, rng)[0]  # noqa: E731
    else:
        act = (lambda x: policy.greedy(x)[0]) if hasattr(policy, "greedy") else (lambda x: policy.mean(x)[0])
    discrete = hasattr(model, "n_actions")
    shape = getattr(env.action_space, "shape", None)
    clip = None if discrete else action_clip(env.action_space)  # the env of training: env(clip(u))
    returns, steps = np.empty(episodes), 0
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=int(seeds[k]))
            total, t, done = 0.0, 0, False
            while not done:
                u = act(np.asarray(obs, dtype=float).reshape(1, -1))
                if not discrete:
                    u = np.asarray(u, dtype=float).reshape(shape)
                    u = clip(u) if clip else u
                obs, r, te, tr, _ = env.step(int(u) if discrete else u)
                total += float(r)
                t += 1
                done = te or tr or (max_steps is not None and t >= max_steps)
            returns[k] = total
            steps += t
    finally:
        env.close()
    return Evaluation(returns, steps, int(seed), bool(stochastic))


# ------------------------------------------------------------------------ training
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
    evaluation : Evaluation
    wall_s : float  -- training time (evaluation excluded).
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


@_single_blas
def train(cfg: GymRunConfig, progress=None) -> GymRunResult:
    """Train on ``cfg.env`` with SelectingWLPS and evaluate the final policy (module docstring).

    ``progress(1)`` is called after every iteration. Bit-identical for a given ``cfg``: the
    sampling stream is ``default_rng(cfg.seed)``, the features' draws are seeded by ``cfg.seed``
    and the evaluation episodes by ``cfg.eval_seed``. BLAS runs on one thread meanwhile
    (:func:`_single_blas`).
    """
    from ..rollout import VectorEnvSampler, make_vector_env
    from ..search.selecting import SelectingWLPS

    if cfg.baseline is not None:
        return train_baseline(cfg, progress)
    if cfg.exploration == "parameter":
        return train_parameter(cfg, progress)
    kind, obs, act = check_task(cfg)
    t0 = time.perf_counter()
    envs = make_vector_env(cfg.env, cfg.n_envs)
    try:
        zero = _zero_model(kind, obs, act, _option(cfg, "variance"))
        sampler = VectorEnvSampler(envs, zero, cfg.samples, np.random.default_rng(cfg.seed))
        batch = sampler(zero.bind(zero.initial_params()))    # = ask() of every candidate at 0
        if batch is None:
            raise ParameterError(f"env: {cfg.env} diverged on the first batch of the zero policy.")
        first = batch.X.copy()
        names, models = candidate_models(cfg, first, kind, act)
        search = SelectingWLPS(models, models[0].initial_params(), weighting=_weighting(cfg),
                               beta=cfg.beta, criterion=cfg.criterion, learner=_learner(cfg, first),
                               select_every=_option(cfg, "select_every"), names=names,
                               max_iter=cfg.iterations)
        returns, steps = [], []
        while True:
            returns.append(float(np.mean(sampler.episode_returns)) if sampler.episode_returns else math.nan)
            steps.append(sampler.env_steps)
            search.tell(batch)
            if progress is not None:
                progress(1)
            if search.done:
                break
            batch = sampler(search.ask())
            if batch is None:
                search.stop_diverged("sampling diverged")
                break
    finally:
        envs.close()
    wall = time.perf_counter() - t0
    res = search.result()
    model = models[res.model_index]
    ev = evaluate(model.bind(res.params), cfg.env, cfg.eval_episodes, cfg.eval_seed,
                  stochastic=cfg.stochastic)
    n = len(returns)
    return GymRunResult(cfg, names, tuple(m.n_params for m in models), int(res.model_index), model,
                        np.asarray(res.params, dtype=float), np.array(returns),
                        np.asarray(res.winners[:n], dtype=np.int64), np.array(steps, dtype=np.int64),
                        first, res.stop_reason, ev, wall)


def episode_length(env_id: str) -> int:
    """The time limit of ``env_id`` (its registered ``max_episode_steps``)."""
    import gymnasium as gym

    H = gym.spec(env_id).max_episode_steps
    if not H:
        raise ParameterError(f"env: {env_id} has no time limit (max_episode_steps), which the episodic "
                             "baselines need; register it with one.")
    return int(H)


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
    first episode end); the others sample like :func:`train`.
    """
    from ..search.baselines.registry import METHODS, Settings

    method = METHODS[cfg.baseline]
    kind, obs, act = check_task(cfg)
    if kind != "gaussian":
        raise ParameterError(f"baseline: the methods of wlps bench learning act with Gaussian policies; "
                             f"{cfg.env} has {act}. Drop --baseline.")
    H = episode_length(cfg.env) if method.episodic else cfg.samples // cfg.n_envs
    M = cfg.samples // H if method.episodic else cfg.n_envs
    if M < 2:
        raise ParameterError(f"samples must hold at least 2 episodes of {H} steps for the episodic "
                             f"baseline {cfg.baseline!r}; use samples >= {2 * H}.")
    settings = Settings(beta=cfg.beta, episode_length=H, n_iter=max(cfg.iterations - 1, 1),
                        hyper=method.tuned(M, H))

    def make_search(model):
        return method.per_trial(model, model.initial_params(), np.random.default_rng([cfg.seed, 1]), settings)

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
    controller, whose return is that of the segment's first episode (on a task that can end
    early the steps after it are taken and counted, not used). The first iteration is a
    zero-policy batch as in :func:`train` (with action noise of variance
    ``options["variance"]``; its states fit the features); the search then runs
    ``iterations - 1`` iterations. One model: ``features`` names one candidate.
    """
    from ..search.parameter import ParameterWLPS

    kind, obs, act = check_task(cfg)
    H = episode_length(cfg.env)
    kl = _option(cfg, "kl") or None

    def make_search(model):
        paper = cfg.learner == "paper"
        return ParameterWLPS(model, episodes=cfg.n_envs, rng=np.random.default_rng([cfg.seed, 1]),
                             variance=_option(cfg, "param_variance"),
                             variance_floor=_option(cfg, "param_variance_floor"), learner=cfg.learner,
                             weighting=_weighting(cfg) if paper else None, beta=cfg.beta, kl=kl,
                             kl_end=_option(cfg, "kl_end") or None,  # the config refuses it without kl
                             kappa=_option(cfg, "kappa"), average_from=_option(cfg, "average_from"),
                             mirrored=_option(cfg, "param_mirrored"), max_iter=max(cfg.iterations - 1, 1))

    return _train_one_model(cfg, kind, obs, act, cfg.n_envs, H, False, make_search, progress, first_noise=True,
                            episodic=True)


def _train_one_model(cfg, kind, obs, act, M, H, action_noise, make_search, progress, *,
                     first_noise=None, episodic=False) -> GymRunResult:
    """The loop of :func:`train_baseline` and :func:`train_parameter`: one search on one model.

    ``M`` sub-environments of ``H`` steps per iteration, with ``action_noise`` or not (each
    starting at a fresh episode if ``episodic``: :class:`~wlps.rollout.VectorEnvSampler`); the
    first batch is the zero policy's (with ``first_noise``, default ``action_noise``: at the
    variance option), whose states fit the first candidate of
    ``cfg.features``; ``make_search(model)`` then builds the search on that model (a learned
    variance switched off: such a search explores by its own rule) and samples its own
    batches, each ``ask()`` a vector or a table ``(M, P)`` of one per sub-environment.
    """
    from ..rollout import VectorEnvSampler, make_vector_env

    t0 = time.perf_counter()
    envs = make_vector_env(cfg.env, M)
    rng = np.random.default_rng(cfg.seed)
    try:
        zero = _zero_model(kind, obs, act, _option(cfg, "variance"))
        first_noise = action_noise if first_noise is None else first_noise
        sampler = VectorEnvSampler(envs, zero, M * H, rng, action_noise=first_noise, episodic=episodic)
        batch = sampler(zero.bind(zero.initial_params()))
        if batch is None:
            raise ParameterError(f"env: {cfg.env} diverged on the first batch of the zero policy.")
        sampler.action_noise = action_noise
        first = batch.X.copy()
        names, models = candidate_models(cfg, first, kind, act)
        model = models[0]
        if getattr(model, "learn_variance", False):
            # such a search optimises the mean and explores by its own rule (parameter
            # perturbations, or its fixed action noise): a learned variance is WLPS's, not its
            model = dataclasses.replace(model, learn_variance=False)
        search = make_search(model)
        sampler.model = model
        # the zero-policy batch fitted the features and counts as the first iteration's budget
        returns = [float(np.mean(sampler.episode_returns)) if sampler.episode_returns else math.nan]
        steps = [sampler.env_steps]
        if progress is not None:
            progress(1)
        while cfg.iterations > 1 and not search.done:
            batch = sampler(search.ask())
            if batch is None:
                search.stop_diverged("sampling diverged")
                break
            returns.append(float(np.mean(sampler.episode_returns)) if sampler.episode_returns else math.nan)
            steps.append(sampler.env_steps)
            search.tell(batch)
            if progress is not None:
                progress(1)
    finally:
        envs.close()
    wall = time.perf_counter() - t0
    res = search.result()
    ev = evaluate(model.bind(res.params), cfg.env, cfg.eval_episodes, cfg.eval_seed, stochastic=cfg.stochastic)
    return GymRunResult(cfg, names[:1], (model.n_params,), 0, model, np.asarray(res.params, dtype=float),
                        np.array(returns), np.zeros(len(returns), dtype=np.int64),
                        np.array(steps, dtype=np.int64), first, res.stop_reason, ev, wall)


def random_evaluation(env_id: str, episodes: int = 100, seed: int = 0) -> Evaluation:
    """The uniformly random policy (``action_space.sample()``, seeded) on the evaluation episodes
    of :func:`evaluate`: the floor a learned policy is compared with."""
    import gymnasium as gym

    from ..envs import register_envs

    register_envs()
    env = gym.make(env_id)
    env.action_space.seed(int(np.random.SeedSequence([_EVAL_STREAM, seed, 2]).generate_state(1)[0]))
    seeds = np.random.SeedSequence([_EVAL_STREAM, seed]).generate_state(episodes)
    returns, steps = np.empty(episodes), 0
    try:
        for k in range(episodes):
            env.reset(seed=int(seeds[k]))
            total, done = 0.0, False
            while not done:
                _, r, te, tr, _ = env.step(env.action_space.sample())
                total += float(r)
                steps += 1
                done = te or tr
            returns[k] = total
    finally:
        env.close()
    return Evaluation(returns, steps, int(seed), True)


# ------------------------------------------------------------------------ saved policies
_POLICY_FORMAT = "wlps.policy/1"


def _classes():
    from ..features import maps
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    return {c.__name__: c for c in (LinearGaussianPolicy, SoftmaxPolicy, maps.Identity, maps.Polynomial,
                                    maps.TotalDegreePolynomial, maps.RBF, maps.Fourier, maps.Standardized,
                                    maps.Columns)}


def _encode(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if type(obj).__name__ not in _classes():
            raise ParameterTypeError(f"cannot save a {type(obj).__name__}; policy.json holds the wlps "
                                     f"policies and feature maps {sorted(_classes())}.")
        return {"type": type(obj).__name__,
                **{f.name: _encode(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, (tuple, list, np.ndarray)):
        return [_encode(v) for v in obj]
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    return obj


def _decode(obj):
    if isinstance(obj, dict):
        classes = _classes()
        kind = obj.get("type")
        if kind not in classes:
            raise ParameterError(f"policy: unknown type {kind!r} in the model specification; expected one "
                                 f"of {sorted(classes)} (a file of another wlps version?).")
        return classes[kind](**{k: _decode(v) for k, v in obj.items() if k != "type"})
    if isinstance(obj, list):
        return tuple(_decode(v) for v in obj)
    return obj


def policy_to_dict(model, params, **extra) -> dict:
    """The model specification and parameters as JSON data (what policy.json holds)."""
    return {"format": _POLICY_FORMAT, "model": _encode(model),
            "params": [float(v) for v in np.asarray(params, dtype=float)], **extra}


def policy_from_dict(data: dict):
    """The bound policy of :func:`policy_to_dict` data (the model rebuilt from its specification)."""
    if not isinstance(data, dict) or data.get("format") != _POLICY_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ParameterError(f"policy: not a wlps policy file (format {got!r}, expected "
                             f"{_POLICY_FORMAT!r}); pass the policy.json that wlps run wrote.")
    try:
        model = _decode(data["model"])
        return model.bind(np.asarray(data["params"], dtype=float))
    except (KeyError, TypeError) as e:
        raise ParameterError(f"policy: the model specification is incomplete or malformed ({e}).") from None


def save_policy(path, model, params, **extra) -> Path:
    """Write policy.json (atomically): enough to rebuild the policy without the run."""
    from ..store import write_json

    return write_json(Path(path), policy_to_dict(model, params, **extra))


def load_policy(path):
    """The policy saved by :func:`save_policy` / ``wlps run``, as a bound model that acts."""
    import json

    try:
        with open(path, "rb") as f:
            data = json.loads(f.read())
    except json.JSONDecodeError as e:
        raise ParameterError(f"policy: {path} is not JSON ({e.msg} at line {e.lineno}).") from None
    return policy_from_dict(data)


# ------------------------------------------------------------------------ run records
def method_label(config: dict) -> str:
    """What a run's config trains, in words (run.json's ``method``, the plot's title, the summary)."""
    if config.get("baseline"):
        return f"baseline {config['baseline']} (no selection: the first family)"
    if config.get("exploration") == "parameter":
        return f"parameter-space WLPS (ours), {config['learner']} learner, one model"
    return f"learner {config['learner']}, criterion {config['criterion']}"


def run_record(res: GymRunResult) -> dict:
    """The run.json data of one run."""
    sel = [res.names[w] if w >= 0 else None for w in res.winners]
    counts = {nm: int(np.sum(res.winners == i)) for i, nm in enumerate(res.names)}
    return {
        "env": res.config.env,
        "method": method_label(res.config.to_dict()),
        "config": res.config.to_dict(),
        "evaluation": res.evaluation.to_dict(),
        "samples": res.samples,
        "evaluation_steps": res.evaluation.steps,
        "final_model": res.model_name,
        "final_n_params": res.n_params[res.model_index],
        "stop_reason": res.stop_reason,
        "candidates": [{"name": nm, "n_params": m} for nm, m in zip(res.names, res.n_params)],
        "selected_counts": counts,
        "iterations": [{"iteration": t, "env_steps": int(s), "mean_episode_return": r,
                        "selected": nm} for t, (s, r, nm) in enumerate(zip(res.env_steps, res.returns, sel))],
        "wall_s": res.wall_s,
    }


# ------------------------------------------------------------------------ seed sweeps
@dataclass(frozen=True)
class SweepConfig:
    """A run at several seeds, one trial per seed (``wlps run --seeds``)."""

    run: GymRunConfig
    seeds: tuple

    def __post_init__(self):
        if not self.seeds:
            raise ParameterError("seeds must list at least one seed, e.g. 0-4.")
        for s in self.seeds:
            check("seed", s, Interval(0, None, integer=True))
        if len(set(self.seeds)) != len(self.seeds):
            raise ParameterError(f"seeds must be distinct; got {list(self.seeds)}.")

    def to_dict(self) -> dict:
        return {"run": self.run.to_dict(), "seeds": list(self.seeds)}


_STOPS = ("max_iter", "converged", "diverged", "negative_weights", "ill_conditioned", "running")


def gym_trials(config: SweepConfig, trials: range, *, n_threads=None) -> dict:
    """Per-trial arrays of the seeds ``config.seeds[i]``, ``i`` in ``trials`` (for
    :func:`~wlps.experiments.runner.run_trials`). Fixed shapes across seeds: iterations padded
    (NaN returns, winner -1, steps -1), parameters padded with NaN to the largest candidate
    with every feature column kept (how many a family keeps depends on the seed's first batch)."""
    out = []
    kind, _, act = check_task(config.run)
    for i in trials:
        res = train(config.run.with_seed(config.seeds[i]))
        I = config.run.iterations
        P = max(m.n_params for m in candidate_models(res.config, res.first_states, kind, act, keep_all=True)[1])
        pad = lambda a, v, dt: np.concatenate([a, np.full(I - a.size, v, dtype=dt)]).astype(dt)  # noqa: E731
        out.append({
            "trial": np.int64(i), "seed": np.int64(config.seeds[i]),
            "returns": pad(res.returns, np.nan, float), "winners": pad(res.winners, -1, np.int64),
            "env_steps": pad(res.env_steps, -1, np.int64),
            "params": np.concatenate([res.params, np.full(P - res.params.size, np.nan)]),
            "model_index": np.int64(res.model_index), "first_states": res.first_states,
            "stop": np.int64(_STOPS.index(res.stop_reason)), "wall_s": np.float64(res.wall_s),
            "eval_returns": res.evaluation.returns, "eval_steps": np.int64(res.evaluation.steps),
        })
    return {k: np.stack([o[k] for o in out]) for k in out[0]}


def result_from_arrays(cfg: GymRunConfig, a: dict, i: int) -> GymRunResult:
    """Trial ``i`` of :func:`gym_trials` arrays as a :class:`GymRunResult` (the candidates
    rebuilt from its first states, exactly as :func:`train` built them)."""
    kind, _, act = check_task(cfg)
    names, models = candidate_models(cfg, a["first_states"][i], kind, act)
    k = int(a["model_index"][i])
    n = int(np.sum(a["env_steps"][i] >= 0))
    ev = Evaluation(np.asarray(a["eval_returns"][i], dtype=float), int(a["eval_steps"][i]),
                    cfg.eval_seed, cfg.stochastic)
    return GymRunResult(cfg, names, tuple(m.n_params for m in models), k, models[k],
                        np.asarray(a["params"][i][: models[k].n_params], dtype=float),
                        np.asarray(a["returns"][i][:n], dtype=float), np.asarray(a["winners"][i][:n]),
                        np.asarray(a["env_steps"][i][:n]), np.asarray(a["first_states"][i]),
                        _STOPS[int(a["stop"][i])], ev, float(a["wall_s"][i]))


def summary_table(records: list[dict]) -> tuple[dict, str]:
    """summary.json data and summary.md text across the seeds' run records."""
    rows = []
    for r in records:
        e = r["evaluation"]
        rows.append({"seed": r["config"]["seed"], "mean_return": e["mean_return"], "std_return": e["std_return"],
                     "episodes": e["episodes"], "samples": r["samples"], "final_model": r["final_model"],
                     "selected_counts": r["selected_counts"], "stop_reason": r["stop_reason"],
                     "wall_s": r["wall_s"]})
    means = np.array([r["mean_return"] for r in rows])
    data = {"env": records[0]["env"], "config": {**records[0]["config"], "seed": None},
            "seeds": [r["seed"] for r in rows], "rows": rows,
            "across_seeds": {"mean_of_means": float(means.mean()), "min_mean": float(means.min()),
                             "max_mean": float(means.max()), "max_samples": max(r["samples"] for r in rows)}}
    c = records[0]["config"]
    lines = [f"# {data['env']}: {len(rows)} seeds", "",
             f"{method_label(c)}, features `{c['features']}`, "
             f"{c['iterations']} iterations x {c['samples']} samples, beta {c['beta']}, options {c['options']}; "
             f"evaluation: {rows[0]['episodes']} seeded episodes (eval seed {c['eval_seed']}, "
             f"{'stochastic' if c['stochastic'] else 'deterministic'} actions).", "",
             "| seed | mean ± sd | env steps | final model | selected (iterations) | stop | train s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        sel = ", ".join(f"{k} x{v}" for k, v in r["selected_counts"].items() if v)
        lines.append(f"| {r['seed']} | {r['mean_return']:.1f} ± {r['std_return']:.1f} | {r['samples']} | "
                     f"{r['final_model']} | {sel} | {r['stop_reason']} | {r['wall_s']:.1f} |")
    a = data["across_seeds"]
    lines += ["", f"Across seeds: mean of means {a['mean_of_means']:.1f}, lowest {a['min_mean']:.1f}, "
              f"highest {a['max_mean']:.1f}; at most {a['max_samples']} env steps.", ""]
    return data, "\n".join(lines)


def parse_seeds(text: str) -> tuple:
    """'0-4' -> (0, 1, 2, 3, 4); '0,3,7' -> (0, 3, 7)."""
    try:
        if "-" in text.strip():
            lo, hi = (int(v) for v in text.split("-", 1))
            seeds = tuple(range(lo, hi + 1))
        else:
            seeds = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ParameterError(f"seeds must be a range such as 0-4 or a list such as 0,3,7; got {text!r}.") from None
    if not seeds:
        raise ParameterError(f"seeds: the range {text!r} is empty; write it low-high, e.g. 0-4.")
    return seeds


# ------------------------------------------------------------------------ files of a run
def write_run(res: GymRunResult, folder) -> list:
    """Write run.json, policy.json and run.png of one run into ``folder``; return the paths.
    The figure is drawn from the saved run.json."""
    from ..plotting import plot_gym_run
    from ..store import read_json, write_json

    folder = Path(folder)
    run = write_json(folder / "run.json", run_record(res))
    pol = save_policy(folder / "policy.json", res.model, res.params, env=res.config.env,
                      model_name=res.model_name, evaluation=res.evaluation.to_dict() | {"returns": None})
    plot_gym_run(read_json(run), folder / "run.png")
    return [run, pol, folder / "run.png"]


def run_sweep(sweep: SweepConfig, out, *, resume=False, overwrite=False, n_jobs=1, backend="sequential",
              address=None, progress=None, report=None) -> tuple[dict, str]:
    """All seeds of ``sweep`` as trials of :func:`~wlps.experiments.runner.run_trials` (one chunk
    per seed: resumable, any joblib backend), then one folder ``out/seed-S`` per seed and
    summary.json / summary.md across seeds. Returns the summary (data, markdown)."""
    from ..store import write_json, write_text
    from .runner import run_trials

    out = Path(out)
    arrays = run_trials(gym_trials, sweep, len(sweep.seeds), chunk_size=1, out_dir=out, resume=resume,
                        overwrite=overwrite, n_jobs=n_jobs, backend=backend, address=address,
                        progress=progress, report=report)
    records = []
    for i, s in enumerate(sweep.seeds):
        res = result_from_arrays(sweep.run.with_seed(s), arrays, i)
        write_run(res, out / f"seed-{s}")
        records.append(run_record(res))
    data, md = summary_table(records)
    write_json(out / "summary.json", data)
    write_text(out / "summary.md", md)
    return data, md
