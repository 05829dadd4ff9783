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

from .._validation import (Interval, NonFiniteError, OneOf, ParameterError, ParameterTypeError, check, check_beta,
                           check_kwargs)
from .gym_defaults import GENERIC, defaults_for

__all__ = ["GymRunConfig", "GymRunResult", "Evaluation", "SweepConfig", "OPTIONS", "train", "TrainingRun",
           "registered_id", "register_feature_map",
           "evaluate", "candidate_models", "check_task", "policy_to_dict", "policy_from_dict",
           "save_policy", "load_policy", "run_record", "gym_trials", "result_from_arrays",
           "summary_table", "seed_statistics", "parse_seeds", "train_baseline", "train_parameter", "method_label", "random_evaluation", "episode_length"]

class _FeatureSpec:
    """The constraint of an option naming one feature family and size, e.g. ``poly:3`` ("": none)."""

    def accepts(self, value) -> bool:
        if value in ("", "policy"):
            return True
        if not isinstance(value, str) or "," in value:
            return False
        try:
            _check_features(value)
        except ParameterError:
            return False
        return True

    def describe(self) -> str:
        return ("one family:size such as 'poly:3', 'policy' (each candidate's own features) or '' (the "
                "polynomial of value_order)")


_ALL = ("paper", "recommended")
_MODES = (("action", "paper"), ("action", "recommended"), ("parameter", "paper"), ("parameter", "recommended"))
_ACTION = (("action", "paper"), ("action", "recommended"))
_PARAM = (("parameter", "paper"), ("parameter", "recommended"))


@dataclass(frozen=True)
class Option:
    """One learner option of ``wlps run --option KEY=VALUE``: declared once, and read by the
    config's validation, the refusal of options a run would not read, the CLI's parsing (its
    type is the default's) and the options table of the docs (:func:`options_table`).

    Attributes
    ----------
    constraint : Interval, OneOf or a constraint object (``accepts``, ``describe``)
    default : the value a run takes when neither the user nor the task's entry gives one
    help : str  -- what it sets
    modes : tuple of (exploration, learner)  -- the runs that read it
    sets : str  -- what it belongs to, in the refusal's words ("the recommended learner", ...)
    criterion : tuple of str or None  -- the criteria that read it (None: all)
    requires : tuple (option, value) or None  -- another option's value it needs
    """

    constraint: object
    default: object
    help: str
    modes: tuple = _MODES
    sets: str = ""
    criterion: tuple | None = None
    requires: tuple | None = None

    def reason(self, cfg) -> str | None:
        """Why ``cfg``'s run would not read this option (with the fix), or None if it does."""
        mode = (cfg.exploration, cfg.learner)
        if mode not in self.modes:
            explorations = {e for e, _ in self.modes}
            if cfg.exploration not in explorations:
                (e,) = explorations
                return f"it sets {self.sets}; add --exploration {e}"
            learners = sorted(lrn for e, lrn in self.modes if e == cfg.exploration)
            return f"it sets {self.sets}; use --learner {' or '.join(learners)}"
        if self.criterion is not None and cfg.criterion not in self.criterion:
            return f"it sets {self.sets}; add --criterion {self.criterion[0]}"
        if self.requires is not None and _option(cfg, self.requires[0]) != self.requires[1]:
            return f"it sets {self.sets}; add --option {self.requires[0]}={self.requires[1]}"
        return None


_REC = "the recommended learner (the paper's refits by the weighted MLE alone)"
_REC_ACTION = (("action", "recommended"),)

#: Learner options: name -> :class:`Option`, the one declaration of each.
OPTIONS = {
    "weighting": Option(OneOf(("rank", "exp", "shift", "discounted")), "rank",
                        "weights that fit and score the candidates: RankReturns, ExponentialReturns, "
                        "ShiftedReturns or the paper's DiscountedReturns (c = 0, positive rewards only)",
                        modes=_ACTION + (("parameter", "paper"),),
                        sets="the weights of the paper's learner (a parameter-space recommended learner weighs "
                             "by the returns minus their mean)"),
    "ess_target": Option(Interval(0.0, 1.0, closed="right"), 0.5,
                         "with weighting 'exp': the ESS fraction the temperature is set to",
                         modes=_ACTION + (("parameter", "paper"),), sets="the temperature of weighting=exp",
                         requires=("weighting", "exp")),
    "select_every": Option(Interval(1, None, integer=True), 1, "choose the model every K iterations",
                           modes=_ACTION, sets="the IC's choice among the models of an action-space run"),
    "variance": Option(Interval(0.0, None, closed="neither"), 1.0, "Gaussian action variance (its start if learned)"),
    "learn_variance": Option(OneOf((False, True)), False, "learn the Gaussian variance", modes=_ACTION,
                             sets="the action noise of an action-space run"),
    "kappa": Option(Interval(0.0, None, closed="neither"), 3.5, "recommended: proximal strength",
                    modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "lam": Option(Interval(0.0, 1.0), 0.9, "recommended: GAE parameter of the advantages", modes=_REC_ACTION,
                  sets=_REC + " of an action-space run"),
    "average_from": Option(Interval(0.0, 1.0), 0.1, "recommended: average the iterates from this fraction on",
                           modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "value_order": Option(Interval(0, 4, integer=True), 2, "recommended: degree of the value fit",
                          modes=_REC_ACTION, sets=_REC + " of an action-space run"),
    "horizon_terms": Option(OneOf((False, True)), True, "recommended: value features of the time to a truncation",
                            modes=_REC_ACTION, sets=_REC + " of an action-space run"),
    "kl": Option(Interval(0.0, None), 0.0,
                 "recommended: the mean KL of each step, a trust-region strength (0: the kappa rule)",
                 modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "value_features": Option(_FeatureSpec(), "",
                             "recommended: fit the value on this feature family (e.g. poly:3), or 'policy' for "
                             "each candidate's own features, not value_order",
                             modes=_REC_ACTION, sets=_REC + " of an action-space run"),
    "variance_floor": Option(Interval(0.0, None, closed="neither"), 1e-6, "lower bound of a learned Gaussian variance",
                             modes=_ACTION, sets="the action noise of an action-space run"),
    "kl_end": Option(Interval(0.0, None), 0.0,
                     "recommended, with kl: the KL target of the last iteration, geometric from kl (0: kl throughout)",
                     modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "param_variance": Option(Interval(0.0, None, closed="neither"), 0.01,
                             "exploration 'parameter': the search distribution's initial variance of every parameter",
                             modes=_PARAM, sets="the parameter-space search"),
    "param_variance_floor": Option(Interval(0.0, None, closed="neither"), 1e-4,
                                   "exploration 'parameter': lower bound of the search distribution's variances",
                                   modes=_PARAM, sets="the parameter-space search"),
    "param_mirrored": Option(OneOf((False, True)), False,
                             "exploration 'parameter': draw the controllers in antithetic pairs mu +- s eps "
                             "(n_envs even)", modes=_PARAM, sets="the parameter-space search"),
    "report": Option(OneOf(("last", "best")), "last",
                     "the policy evaluated and saved: the learner's report (its last or averaged iterate) or the "
                     "best iterate, whose batch had the highest mean episode return",
                     modes=_ACTION, sets="the iterate an action-space WLPS run reports"),
    "race_delta": Option(Interval(0.0, 1.0, closed="neither"), 0.05,
                         "criterion race: the chance of dropping the best candidate (its confidence bounds)",
                         modes=_ACTION, sets="the race of the candidates", criterion=("race",)),
    "race_window": Option(Interval(1, None, integer=True), 2,
                          "criterion race: batches whose episodes score a candidate",
                          modes=_ACTION, sets="the race of the candidates", criterion=("race",)),
    "race_min_batches": Option(Interval(1, None, integer=True), 2,
                               "criterion race: own batches of every candidate before the first comparison",
                               modes=_ACTION, sets="the race of the candidates", criterion=("race",)),
    "race_deadline": Option(Interval(0.0, 1.0, closed="right"), 0.35,
                            "criterion race: share of the budget after which the best mean is kept",
                            modes=_ACTION, sets="the race of the candidates", criterion=("race",)),
}


def options_table() -> str:
    """The markdown table of :data:`OPTIONS` (the docs' options table is this text)."""
    names = {("action", "paper"): "action/paper", ("action", "recommended"): "action/recommended",
             ("parameter", "paper"): "parameter/paper", ("parameter", "recommended"): "parameter/recommended"}
    lines = ["| key | default | constraint | read by (exploration/learner) | meaning |", "|---|---|---|---|---|"]
    for k, o in OPTIONS.items():
        desc = o.constraint.describe() if hasattr(o.constraint, "describe") else str(o.constraint)
        read = "all" if o.modes == _MODES else ", ".join(names[m] for m in o.modes)
        if o.criterion:
            read += f"; criterion {'/'.join(o.criterion)}"
        if o.requires:
            read += f"; with {o.requires[0]}={o.requires[1]}"
        lines.append(f"| `{k}` | `{o.default!r}` | {desc} | {read} | {o.help} |")
    return "\n".join(lines)


#: The stream of the evaluation episodes (apart from any training stream).
_EVAL_STREAM = 0x6576616C


def _option(cfg, name):
    return cfg.options.get(name, OPTIONS[name].default)


def _refuse_unused_options(cfg, given) -> None:
    """A ParameterError for an option the user gave that ``cfg``'s run never reads
    (:meth:`Option.reason`; a task's own defaults may carry options of its default mode, and are
    not checked). A baseline trains by its own rule: of the learner's options only ``report``
    and the race's, which no baseline reads, are refused there (the others are not checked)."""
    for key in given:
        if cfg.baseline is not None:
            why = ("it sets a WLPS run, and a baseline trains by its own rule; drop --baseline"
                   if key == "report" or key.startswith("race_") else None)
        else:
            why = OPTIONS[key].reason(cfg)
        if why:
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
    ``env`` is a Gymnasium id, or ``"module:Id"`` (the module is imported first, as
    ``gymnasium.make`` does, so that it registers ``Id``); ``env_kwargs`` are passed to
    ``gymnasium.make`` for the training and the evaluation envs.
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
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.env, str) or not self.env:
            raise ParameterTypeError(f"env must be a Gymnasium id such as 'CartPole-v1'; got {self.env!r}.")
        if not isinstance(self.env_kwargs, dict) or not all(isinstance(k, str) for k in self.env_kwargs):
            raise ParameterTypeError(f"env_kwargs must be a dict of keyword arguments of gymnasium.make, e.g. "
                                     f"{{'g': 9.81}}; got {self.env_kwargs!r}.")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        check("policy", self.policy, OneOf(("auto", "gaussian", "softmax")))
        check("criterion", self.criterion, OneOf(("ic", "wll", "race")))
        check("learner", self.learner, OneOf(("paper", "recommended")))
        check("exploration", self.exploration, OneOf(("action", "parameter")))
        check("iterations", self.iterations, Interval(1, None, integer=True))
        check("samples", self.samples, Interval(2, None, integer=True))
        check("seed", self.seed, Interval(0, None, integer=True))
        if self.exploration == "parameter":  # the discount of each episode's return: 1 is undiscounted
            check_beta(self.beta, episodic=True)
        else:
            check_beta(self.beta)
        check("n_envs", self.n_envs, Interval(1, None, integer=True))
        check("eval_episodes", self.eval_episodes, Interval(1, None, integer=True))
        check("eval_seed", self.eval_seed, Interval(0, None, integer=True))
        if self.samples % self.n_envs:
            raise ParameterError(f"samples must be a multiple of n_envs = {self.n_envs}; got {self.samples}.")
        check_kwargs("options", dict(self.options), list(OPTIONS))
        for k, v in self.options.items():
            check(k, v, OPTIONS[k].constraint)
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
    def for_task(cls, env: str, *, kind: str | None = None, **given) -> "GymRunConfig":
        """The config of ``env``: its :data:`~wlps.experiments.gym_defaults.TASK_DEFAULTS` entry
        (a task without one: the generic defaults of its policy ``kind``, "softmax" or
        "gaussian", read from the env's action space when not given), then every field of
        ``given`` that is not None (``options`` update the entry's). A ``baseline`` explores by
        its own rule: it runs with ``exploration="action"`` unless ``exploration`` is given (and
        then refused if it is "parameter"). ``exploration="parameter"`` on a task whose entry
        explores in action space searches one model: the first of the entry's candidates
        (``poly:1`` of the generic set) unless ``features`` is given."""
        if kind is None and given.get("policy") in ("softmax", "gaussian"):
            kind = given["policy"]
        d = defaults_for(env, kind if kind is not None else _action_kind(env))
        # every setting of the entry that is a config field (not its provenance: tuning_seeds,
        # note), derived rather than listed, so a new TaskDefaults field cannot be dropped here
        ours = {f.name for f in dataclasses.fields(cls)}
        base = {f.name: getattr(d, f.name) for f in dataclasses.fields(d) if f.name in ours}
        base["options"] = dict(d.options)
        opts = given.pop("options", None) or {}
        if given.get("baseline") is not None and given.get("exploration") is None:
            base["exploration"] = "action"  # a baseline explores by its own rule, not by the task's
        if (given.get("exploration") == "parameter" and given.get("features") is None
                and base["exploration"] != "parameter"):
            # a parameter-space run searches one model: the first of the task's candidates
            base["features"] = _first_family(base["features"])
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


def _first_family(spec: str) -> str:
    """The first family:size of a features spec ('poly:1-3,rbf:32' -> 'poly:1')."""
    head = spec.split(",")[0]
    family, _, sizes = head.partition(":")
    return f"{family}:{sizes.split('-')[0]}" if sizes else head


def _action_kind(env_id) -> str | None:
    """"softmax" for a Discrete action space, "gaussian" otherwise, None if ``env_id`` cannot
    be made here (then :func:`check_task` says why, in one line). Only for a task without an
    entry of its own."""
    from .gym_defaults import TASK_DEFAULTS

    if not isinstance(env_id, str) or env_id in TASK_DEFAULTS:
        return None
    try:
        import gymnasium as gym
        from gymnasium import spaces

        from ..envs import register_envs

        register_envs()
        env = gym.make(registered_id(env_id))
        try:
            return "softmax" if isinstance(env.action_space, spaces.Discrete) else "gaussian"
        finally:
            env.close()
    except Exception:  # noqa: BLE001 - any failure is reported by check_task, where it has its line
        return None


def _check_features(spec: str, d_x: int | None = None) -> int:
    """Parse ``spec`` as :func:`feature_families` would, and bound its sizes
    (:func:`~wlps.features.maps.family_sizes`), before anything is built; return its number of
    candidates. ``d_x`` None: the state dimension is not known yet."""
    from ..features.maps import family_sizes

    if not isinstance(spec, str):
        raise ParameterTypeError(f"features must be a spec string such as 'poly:1-3,rbf:10-50'; got {spec!r}.")
    try:
        return len(family_sizes(spec, d_x))
    except ParameterError as e:
        raise type(e)(f"features: {e} (spec {spec!r})") from None


# ------------------------------------------------------------------------ the task
def registered_id(env: str) -> str:
    """The Gymnasium id of ``env``, importing its module first when ``env`` is ``"module:Id"``
    (as ``gymnasium.make`` does: the module registers ``Id`` when imported)."""
    import importlib

    module, sep, name = env.rpartition(":")
    if not sep:
        return env
    try:
        importlib.import_module(module)
    except ImportError as e:
        raise ParameterError(f"env: cannot import the module {module!r} of {env!r} ({e}); put it on "
                             "PYTHONPATH, or pass a registered id such as 'CartPole-v1'.") from None
    return name


def check_task(cfg: GymRunConfig, env=None):
    """Raise a one-line typed error if ``cfg.env`` (or ``env``) is not a task wlps can act in.

    Returns ``(kind, observation_space, action_space)`` with ``kind`` "softmax" or "gaussian".
    Without ``env``, builds one env of the id ``cfg.env`` (with ``cfg.env_kwargs``) to read its
    spaces (no step is taken); with ``env`` (a ``gymnasium.Env`` or a
    ``gymnasium.vector.VectorEnv``, the single-env spaces of the latter), reads them from it.
    """
    import gymnasium as gym
    from gymnasium import spaces

    from ..envs import register_envs
    from ..envs.spaces import check_action_space, check_observation_space

    if env is not None:
        vector = hasattr(env, "single_action_space")
        obs = env.single_observation_space if vector else env.observation_space
        act = env.single_action_space if vector else env.action_space
    else:
        register_envs()
        env_id = registered_id(cfg.env)
        try:
            gym.spec(env_id)
        except gym.error.Error as e:
            raise ParameterError(f"env: unknown Gymnasium id {cfg.env!r} ({' '.join(str(e).split())}). "
                                 "Use a registered id such as 'CartPole-v1'.") from None
        made = make_env(env_id, **cfg.env_kwargs)
        try:
            obs, act = made.observation_space, made.action_space
        finally:
            made.close()
    check_observation_space(obs, "env")
    kind = cfg.policy
    if kind == "auto":
        kind = "softmax" if isinstance(act, spaces.Discrete) else "gaussian"
    check_action_space(act, gaussian=kind == "gaussian", where="env")
    _check_sizes(cfg, obs, act, kind)
    check_eval_episodes(cfg.eval_episodes)  # before the training, not after it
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


def make_env(env_id: str, **kwargs):
    """``gymnasium.make(env_id)``, with a one-line ParameterError naming the ``pip install``
    that fixes an id whose extra is missing (Box2D, jax, shimmy, the mujoco-py ``-v2`` ids)."""
    import warnings

    import gymnasium as gym

    try:
        with warnings.catch_warnings(record=True) as caught:  # shown if the env is made
            warnings.simplefilter("always")
            env = gym.make(env_id, **kwargs)
        for w in caught:  # a failed make's "-v2 is out of date" would be a second line
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return env
    except (gym.error.DependencyNotInstalled, ImportError) as e:
        msg = " ".join(str(e).split()).rstrip(".")
        if isinstance(e, ModuleNotFoundError) and e.name:
            msg += f"; pip install {e.name.split('.')[0]}"
        elif "pip install" not in msg and "gymnasium-robotics" in msg:
            msg += "; pip install gymnasium-robotics, or use the id's -v5 version"
        elif "pip install" not in msg:
            msg += f"; install the package that {env_id} needs (see its Gymnasium page)"
        raise ParameterError(f"env: {env_id} needs a package that is not installed: {msg}.") from None


def _check_sizes(cfg, obs, act, kind) -> None:
    """Refuse, before any env step, features above the stated limits on the real state
    dimension and a run whose batches need more memory than the machine has.

    The estimate (8-byte floats): a batch holds ``samples`` rows of the state, action, reward,
    return and flags, and the first batch is kept; each candidate is fitted with its
    ``samples x features`` design matrix and ``samples x n_params`` scores (three such arrays
    at once, with the fit's workspace) and an ``n_params^2`` information matrix (four)."""
    from .._memory import check_memory
    from ..features.maps import family_sizes

    d_x = int(np.prod(obs.shape)) if getattr(obs, "shape", None) else 1
    per_feature = int(act.n) if kind == "softmax" else int(np.prod(act.shape))
    try:
        sizes = family_sizes(cfg.features, d_x)
    except ParameterError as e:
        raise type(e)(f"features: {e} (spec {cfg.features!r})") from None
    n = cfg.samples
    largest = max(m * per_feature for _, m in sizes)
    batch = 8.0 * (n * (3 * d_x + 2 * per_feature + 8) + 3 * n * largest + 4 * largest**2)
    record = 24.0 * cfg.iterations  # a return, a winner and a step count per iteration
    name = max(sizes, key=lambda t: t[1])[0]
    if record > batch:
        check_memory("iterations", batch + record, f"a record of {cfg.iterations:,} iterations",
                     "use fewer --iterations.")
    check_memory("samples", batch + record, f"a batch of {n:,} samples fitted with the candidate {name} "
                 f"({largest:,} parameters)", "use fewer --samples or smaller --features.")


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
    """The learner of the selected model (``learner(model, start, max_iter=...)``, as
    :class:`~wlps.search.selecting.SelectingWLPS` calls it), or None for the paper's. With
    ``value_features='policy'`` the value is fitted on that model's own features."""
    if cfg.learner == "paper":
        return None
    from ..features.maps import feature_families
    from ..search.proximal import ProximalWLPS
    from ..search.weightings import Advantages

    spec = _option(cfg, "value_features")
    fixed = feature_families(spec, X, cfg.seed)[0][1] if spec not in ("", "policy") else None

    def learner(model, start, **kwargs):
        vmap = model.features if spec == "policy" else fixed
        adv = Advantages(cfg.beta, _option(cfg, "lam"), value_order=_option(cfg, "value_order"),
                         horizon_terms=_option(cfg, "horizon_terms"), value_map=vmap)
        return ProximalWLPS(model, start, weighting=adv, kappa=_option(cfg, "kappa"),
                            average_from=_option(cfg, "average_from"), kl=_option(cfg, "kl") or None,
                            kl_end=_option(cfg, "kl_end") or None, **kwargs)

    return learner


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


def evaluate(policy, env_id, episodes: int = 100, seed: int = 0, *, stochastic: bool = False,
             max_steps: int | None = None, env_kwargs: dict | None = None) -> Evaluation:
    """Run ``episodes`` seeded episodes of ``policy`` (a bound model) on ``env_id``.

    ``env_id`` is a Gymnasium id (``"module:Id"`` imports the module first; the env is made
    with ``env_kwargs``) or a ``gymnasium.Env``, which is reset and stepped but not closed.

    Episode ``k`` starts from ``reset(seed=s_k)``, ``s_k`` the k-th word of
    ``SeedSequence([EVAL, seed])``: the same episodes for every policy and every call.
    Deterministic by default (the mean action of a Gaussian policy, the most probable action of
    a softmax one); ``stochastic=True`` samples the policy from ``default_rng([EVAL, seed, 1])``.
    A Box action is clipped to the action space's finite bounds before ``env.step``, as the
    training samplers do (:func:`~wlps.rollout.action_clip`). An episode ends at the env's own
    termination or truncation (its ``TimeLimit``), or after ``max_steps`` if given.
    """
    from ..envs import register_envs
    from ..rollout import action_clip

    check("episodes", episodes, Interval(1, None, integer=True))
    check("seed", seed, Interval(0, None, integer=True))
    check_eval_episodes(episodes)
    register_envs()
    given = not isinstance(env_id, str)
    env = env_id if given else make_env(registered_id(env_id), **(env_kwargs or {}))
    seeds = np.random.SeedSequence([_EVAL_STREAM, seed]).generate_state(episodes)
    rng = np.random.default_rng([_EVAL_STREAM, seed, 1])
    model, p = policy.model, policy.params
    discrete = hasattr(model, "n_actions")
    start = int(getattr(env.action_space, "start", 0)) if discrete else 0  # Discrete(n, start)

    def act(x):
        with np.errstate(over="raise", invalid="raise"):  # an overflow is an error, not a warning
            try:
                scores = model.mean(p, x)  # the action mean, or the probabilities
                # deterministic: the mean, or the most probable action (policy.greedy's)
                u = model.sample(p, x, rng)[0] if stochastic else (
                    np.argmax(scores, axis=1)[0] if discrete else scores[0])
            except FloatingPointError:
                scores = np.array([math.inf])
        if not np.all(np.isfinite(scores)):
            raise NonFiniteError(f"policy: its action {'probabilities overflow' if discrete else 'mean overflows'} "
                                 f"at a state of the evaluation (largest |parameter| {np.max(np.abs(p)):.3g}); "
                                 f"the parameters are not ones a run produces.")
        return u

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
                obs, r, te, tr, _ = env.step(int(u) + start if discrete else u)
                total += float(r)
                t += 1
                done = te or tr or (max_steps is not None and t >= max_steps)
            returns[k] = total
            steps += t
    finally:
        if not given:
            env.close()
    return Evaluation(returns, steps, int(seed), bool(stochastic))


def check_eval_episodes(episodes: int) -> None:
    """Refuse, before any env is made, more evaluation episodes than memory holds (a seed and a
    return per episode, 12 bytes: ``--episodes 10000000000`` needs 112 GiB)."""
    from .._memory import check_memory

    check_memory("episodes", 12.0 * episodes, f"{episodes:,} evaluation episodes (a seed and a return each)",
                 "use fewer --episodes (100 is the default).")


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


def _race_settings(cfg) -> dict:
    return {"delta": _option(cfg, "race_delta"), "window": _option(cfg, "race_window"),
            "min_batches": _option(cfg, "race_min_batches"), "deadline": _option(cfg, "race_deadline")}


class _Until:
    """``search`` as :func:`~wlps.search.driver.drive` sees it when it should stop once it has
    taken ``batches`` batches (its ``batches`` count) or stopped on its own."""

    def __init__(self, search, batches: int):
        self.search, self.batches = search, int(batches)

    @property
    def done(self) -> bool:
        return self.search.done or self.search.batches >= self.batches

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


class TrainingRun:
    """The live state of one action-space WLPS run: :func:`train` in pieces.

    Building it samples the first batch (the zero policy's; or ``start``'s), builds the
    candidates on its states and the :class:`~wlps.search.race.Race` of their searches, and
    tells the race that batch. :meth:`advance` drives the race with
    :func:`~wlps.search.driver.drive` until it has taken a number of batches in all (the first
    included) or stopped; :meth:`result` reads what it has found; :meth:`close` closes its envs.
    :func:`train` is ``TrainingRun(cfg)``, ``advance(cfg.iterations)``, ``close()`` and
    ``result(evaluation=True)``; advancing in several calls gives bit for bit the run of one call
    (the same race and samplers, driven by the same loop, the pauses between calls aside).

    Parameters
    ----------
    cfg : GymRunConfig
        An action-space WLPS config (no ``baseline``, ``exploration="action"``).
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
        Start from this policy instead of the zero policy: the first batch is drawn with it
        (with its exploration noise) and it is the one candidate.
    stream : tuple of int
        Words put after ``cfg.seed`` in every sampler stream: ``()`` gives :func:`train`'s
        streams (``default_rng(cfg.seed)`` for stream 0, ``default_rng([cfg.seed, k])``).
    progress : callable, optional
        ``progress(k)`` after the first batch and after every round (``k`` its batches).
    """

    @_single_blas
    def __init__(self, cfg: GymRunConfig, *, env=None, make_envs=None, max_batches=None, start=None,
                 stream=(), progress=None):
        from ..rollout import VectorEnvSampler, make_vector_env
        from ..search.race import Race
        from ..search.selecting import SelectingWLPS

        if cfg.baseline is not None or cfg.exploration != "action":
            raise ParameterError("a TrainingRun trains action-space WLPS; drop baseline and use "
                                 "exploration='action' (train() runs the others).")
        kind, obs, act = check_task(cfg, env)
        self.cfg, self.kind, self.observation_space, self.action_space = cfg, kind, obs, act
        t0 = time.perf_counter()
        if make_envs is None:
            env_id = registered_id(cfg.env)
            make_envs = lambda k: make_vector_env(env_id, cfg.n_envs, **cfg.env_kwargs)  # noqa: E731
        stream = tuple(int(w) for w in stream)
        rng = lambda *k: np.random.default_rng([cfg.seed, *stream, *k] if stream or k else cfg.seed)  # noqa: E731
        if start is None:
            first_model = _zero_model(kind, obs, act, _option(cfg, "variance"))
            first_policy = first_model.bind(first_model.initial_params())   # = ask() of every candidate at 0
        else:
            first_model, first_policy = start[0], start[0].bind(start[1])
        sampler = VectorEnvSampler(make_envs(0), first_model, cfg.samples, rng())
        self._pool = pool = _SamplerPool(sampler, lambda k: VectorEnvSampler(make_envs(k), first_model, cfg.samples,
                                                                             rng(k)))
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

            def search(ms, nm):
                p0 = ms[0].initial_params() if start is None else np.asarray(start[1], dtype=float)
                return SelectingWLPS(ms, p0, weighting=_weighting(cfg), beta=cfg.beta,
                                     criterion="ic" if racing else cfg.criterion, learner=_learner(cfg, first),
                                     select_every=_option(cfg, "select_every"), names=nm, max_iter=planned)

            groups = [([m], [nm]) for nm, m in zip(names, models)] if racing else [(models, names)]
            self.race = Race([search(ms, nm) for ms, nm in groups], max_batches=planned,
                             names=names if racing else ("+".join(names),), **_race_settings(cfg))
            self.race.tell_shared(batch)
        except BaseException:
            pool.close()
            raise
        self.names, self.models, self.first_states, self.racing = names, models, first, racing
        self._first_steps = batch.env_steps
        if progress is not None:
            progress(1)
        self.wall_s = time.perf_counter() - t0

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
        """Every env step of every sampler stream so far."""
        return self._pool.env_steps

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
        """Close the envs of every sampler stream (the race's state stays readable)."""
        self._pool.close()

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
        if self.racing:
            model_index, winners = k, rec.leader.copy()
        else:
            model_index, winners = int(res.model_index), np.asarray(res.winners[:rec.leader.size], dtype=np.int64)
        params = np.asarray(res.params, dtype=float)
        best = race.best_iterate() if _option(cfg, "report") == "best" else None
        if best is not None:  # the iterate whose batch returned most, in whichever model drew it
            model_index = next(i for i, m in enumerate(models) if m is best[1].model)
            params = np.asarray(best[1].params, dtype=float)
        model = models[model_index]
        ev = None
        if evaluation:
            ev = evaluate(model.bind(params), cfg.env, cfg.eval_episodes, cfg.eval_seed,
                          stochastic=cfg.stochastic, env_kwargs=cfg.env_kwargs)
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
    (Algorithm 2, reading (a)). It runs as one :class:`TrainingRun`, advanced to
    ``cfg.iterations`` batches in one go.

    ``progress(k)`` is called after every round with its number of batches. Bit-identical for
    a given ``cfg``: stream 0 draws from ``default_rng(cfg.seed)``, stream ``k`` from
    ``default_rng([cfg.seed, k])``, the features' draws are seeded by ``cfg.seed`` and the
    evaluation episodes by ``cfg.eval_seed``. BLAS runs on one thread meanwhile
    (:func:`_single_blas`).
    """
    if cfg.baseline is not None:
        return train_baseline(cfg, progress)
    if cfg.exploration == "parameter":
        return train_parameter(cfg, progress)
    run = TrainingRun(cfg, progress=progress)
    try:
        run.advance(cfg.iterations, progress)
    finally:
        run.close()
    return run.result(evaluation=True)


def episode_length(env_id: str) -> int:
    """The time limit of ``env_id`` (its registered ``max_episode_steps``)."""
    import gymnasium as gym

    H = gym.spec(registered_id(env_id)).max_episode_steps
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
    H = episode_length(cfg.env) if method.episodic else cfg.samples // cfg.n_envs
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
    from ..search.driver import drive

    t0 = time.perf_counter()
    envs = make_vector_env(registered_id(cfg.env), M, **cfg.env_kwargs)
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


#: Feature maps a user registered (:func:`register_feature_map`), by class name.
_REGISTERED_MAPS: dict = {}


def register_feature_map(cls):
    """Let policy files hold ``cls``, a user-defined feature map, by its class name.

    ``cls`` must be a frozen dataclass subclass of :class:`~wlps.features.maps.FeatureMap`
    whose fields are JSON values (numbers, strings, booleans, None, nested lists; a file's
    lists come back as tuples, so convert them in ``__post_init__`` if the map needs arrays)
    or other saveable maps. A saved policy names the class; loading it calls ``cls(**fields)``
    on the class registered under that name in the loading process, so the user's module
    must be imported (and register the class) before the load: the file itself never names
    code to import or run. Returns ``cls``, so it can decorate the class definition.
    Registering the same class again does nothing; another class of a taken name is refused.
    """
    from ..features.maps import FeatureMap

    if not (isinstance(cls, type) and issubclass(cls, FeatureMap) and dataclasses.is_dataclass(cls)):
        raise ParameterTypeError(f"register_feature_map needs a dataclass subclass of wlps.FeatureMap; got "
                                 f"{cls!r}. Decorate the map with @dataclasses.dataclass(frozen=True).")
    taken = _classes().get(cls.__name__)
    if taken is not None and taken is not cls:
        raise ParameterError(f"register_feature_map: the name {cls.__name__!r} is taken by "
                             f"{taken.__module__}.{taken.__qualname__}; rename the class.")
    _REGISTERED_MAPS[cls.__name__] = cls
    return cls


def _classes():
    from ..features import maps
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    return {**_REGISTERED_MAPS,
            **{c.__name__: c for c in (LinearGaussianPolicy, SoftmaxPolicy, maps.Identity, maps.Polynomial,
                                       maps.TotalDegreePolynomial, maps.RBF, maps.Fourier, maps.Standardized,
                                       maps.Columns)}}


def _encode(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if _classes().get(type(obj).__name__) is not type(obj):
            raise ParameterTypeError(f"cannot save a {type(obj).__name__}; policy.json holds the wlps "
                                     f"policies and feature maps {sorted(_classes())}, and the maps "
                                     f"registered with wlps.register_feature_map(cls).")
        return {"type": type(obj).__name__,
                **{f.name: _encode(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, (tuple, list, np.ndarray)):
        return [_encode(v) for v in obj]
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    return obj


#: What a policy.json may be: its size on disk and the depth of its model specification (a
#: policy of wlps run is a few kB to a few MB, nested at most ~6 deep); checked before parsing.
MAX_POLICY_BYTES = 64 * 2**20
MAX_POLICY_DEPTH = 32


def _decode(obj, depth: int = 0):
    if depth > MAX_POLICY_DEPTH:
        raise ParameterError(f"policy: the model specification is nested more than {MAX_POLICY_DEPTH} "
                             f"deep, deeper than any wlps policy; pass the policy.json that wlps run wrote.")
    if isinstance(obj, dict):
        classes = _classes()
        kind = obj.get("type")
        if not isinstance(kind, str) or kind not in classes:
            raise ParameterError(f"policy: unknown type {kind!r} in the model specification; expected one "
                                 f"of {sorted(classes)} (a file of another wlps version, or a user's map: import its "
                                 f"module, which calls wlps.register_feature_map, before loading).")
        fields = {k: _decode(v, depth + 1) for k, v in obj.items() if k != "type"}
        try:
            return classes[kind](**fields)
        except ParameterError as e:
            raise type(e)(f"policy: {kind}: {e}") from None
        except (TypeError, ValueError) as e:  # an unknown or missing field, a value of the wrong kind
            raise ParameterError(f"policy: the {kind} in the model specification is malformed "
                                 f"({' '.join(str(e).split())}).") from None
    if isinstance(obj, list):
        return tuple(_decode(v, depth + 1) for v in obj)
    return obj


def _finite_params(raw, model) -> np.ndarray:
    """The ``params`` of a policy file as a finite float vector of the model's size, or a
    one-line ParameterError (a string, ragged lists, null, NaN, inf, booleans)."""
    if not isinstance(raw, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                            for v in raw):
        got = type(raw).__name__ if not isinstance(raw, list) else next(
            type(v).__name__ if v is not None else "null" for v in raw
            if not isinstance(v, (int, float)) or isinstance(v, bool))
        raise ParameterError(f"policy: params must be a flat list of numbers; got {got} "
                             f"(pass the policy.json that wlps run wrote).")
    try:
        p = np.array(raw, dtype=float)
    except OverflowError:  # an integer beyond float
        p = np.array([math.inf])
    if not np.isfinite(p).all():
        bad = np.flatnonzero(~np.isfinite(p))
        raise ParameterError(f"policy: params must be finite; {bad.size} of {p.size} are nan or inf "
                             f"(first at index {bad[0]}), so the policy would act on no number.")
    if p.size != model.n_params:
        raise ParameterError(f"policy: params has {p.size} values but the model takes {model.n_params}; "
                             f"the file is edited or truncated.")
    return p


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
    for key in ("model", "params"):
        if key not in data:
            raise ParameterError(f"policy: the file has no {key!r}; pass the policy.json that wlps run wrote.")
    if not isinstance(data["model"], dict):
        raise ParameterError(f"policy: model must be an object with a 'type' (the policy class); got a "
                             f"{type(data['model']).__name__}.")
    model = _decode(data["model"])
    if not hasattr(model, "bind") or not hasattr(model, "n_params"):
        raise ParameterError(f"policy: model is a {type(model).__name__}, not a policy (LinearGaussianPolicy "
                             f"or SoftmaxPolicy).")
    try:
        return model.bind(_finite_params(data["params"], model))
    except (KeyError, TypeError) as e:
        raise ParameterError(f"policy: the model specification is incomplete or malformed ({e}).") from None


def save_policy(path, model, params, **extra) -> Path:
    """Write policy.json (atomically): enough to rebuild the policy without the run."""
    from ..store import write_json

    return write_json(Path(path), policy_to_dict(model, params, **extra))


def load_policy(path):
    """The policy saved by :func:`save_policy` / ``wlps run``, as a bound model that acts."""
    return policy_from_dict(read_policy_file(path))


def read_policy_file(path):
    """The JSON data of a policy file (policy.json, or an Agent save), checked before and while
    it is parsed: its size, UTF-8, no NaN/Infinity constants, its nesting; a one-line
    ParameterError for each."""
    import json

    size = Path(path).stat().st_size
    if size > MAX_POLICY_BYTES:
        raise ParameterError(f"policy: {path} holds {size:,} bytes, more than the limit of "
                             f"{MAX_POLICY_BYTES // 2**20} MiB for a policy file (a wlps policy is a few kB "
                             f"to a few MB); pass the policy.json that wlps run wrote.")

    def no_constant(name):  # NaN, Infinity: not JSON, and no policy of wlps run holds them
        raise ValueError(f"{name} is not a JSON number")

    try:
        with open(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"), parse_constant=no_constant)
    except json.JSONDecodeError as e:
        raise ParameterError(f"policy: {path} is not JSON ({e.msg} at line {e.lineno}).") from None
    except UnicodeDecodeError as e:
        raise ParameterError(f"policy: {path} is not UTF-8 text (byte {e.start}); pass the policy.json "
                             f"that wlps run wrote.") from None
    except RecursionError:
        raise ParameterError(f"policy: {path} is nested deeper than any wlps policy (more than "
                             f"{MAX_POLICY_DEPTH} levels); pass the policy.json that wlps run wrote.") from None
    except ValueError as e:
        raise ParameterError(f"policy: {path}: {e}; pass the policy.json that wlps run wrote.") from None
    return data


# ------------------------------------------------------------------------ run records
def method_label(config: dict) -> str:
    """What a run's config trains, in words (run.json's ``method``, the plot's title, the summary)."""
    if config.get("baseline"):
        return f"baseline {config['baseline']} (no selection: the first family)"
    if config.get("exploration") == "parameter":
        return f"parameter-space WLPS (ours), {config['learner']} learner, one model"
    if config.get("criterion") == "race":
        return f"learner {config['learner']}, race of the candidates on their own returns (ours)"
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
        **({"race": res.race.to_dict()} if res.race is not None else {}),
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
            **(_race_arrays(res.race, I) if res.race is not None else {}),
        })
    return {k: np.stack([o[k] for o in out]) for k in out[0]}




def _race_arrays(rec, I: int) -> dict:
    """A :class:`~wlps.search.race.RaceRecord` as fixed-shape arrays of one trial (rounds
    padded to ``I`` with NaN, -1)."""
    from ..search.race import DROP_REASONS

    R = rec.leader.size
    pad = lambda a, v, dt: np.concatenate([a, np.full((I - R,) + a.shape[1:], v, dtype=dt)]).astype(dt)  # noqa: E731
    return {"race_mean": pad(rec.mean, np.nan, float), "race_se": pad(rec.se, np.nan, float),
            "race_n": pad(rec.n, -1, np.int64), "race_steps": pad(rec.steps, -1, np.int64),
            "race_batch_return": pad(rec.batch_return, np.nan, float),
            "race_leader": pad(rec.leader, -1, np.int64), "race_dropped_round": rec.dropped_round,
            "race_dropped_reason": np.array([DROP_REASONS.index(w) for w in rec.dropped_reason], dtype=np.int64),
            "race_dropped_steps": rec.dropped_steps, "race_decided": np.int64(rec.decided_steps),
            "race_winner": np.int64(rec.winner), "race_z": np.float64(rec.z), "race_delta": np.float64(rec.delta)}


def _race_from_arrays(names, a: dict, i: int):
    from ..search.race import DROP_REASONS, RaceRecord

    R = int(np.sum(a["race_leader"][i] >= 0))
    return RaceRecord(tuple(names), a["race_mean"][i][:R], a["race_se"][i][:R], a["race_n"][i][:R],
                      a["race_steps"][i][:R], a["race_batch_return"][i][:R], a["race_leader"][i][:R],
                      np.asarray(a["race_dropped_round"][i]),
                      tuple(DROP_REASONS[int(c)] for c in a["race_dropped_reason"][i]),
                      np.asarray(a["race_dropped_steps"][i]), int(a["race_decided"][i]), int(a["race_winner"][i]),
                      float(a["race_z"][i]), float(a["race_delta"][i]))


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
                        _STOPS[int(a["stop"][i])], ev, float(a["wall_s"][i]),
                        race=_race_from_arrays(names, a, i) if "race_leader" in a else None)


def seed_statistics(means, *, confidence: float = 0.95, seed: int = 0) -> dict:
    """Across-seed statistics of per-seed mean returns: the mean, the interquartile mean (the
    mean of the middle 50 %, ``scipy.stats.trim_mean(x, 0.25)``, rliable's IQM) and a
    percentile-bootstrap confidence interval of the mean (``scipy.stats.bootstrap``, 9999
    resamples from ``default_rng(seed)``; None with fewer than 2 seeds)."""
    from scipy import stats

    x = np.asarray(means, dtype=float)
    out = {"mean": float(x.mean()), "iqm": float(stats.trim_mean(x, 0.25)), "min": float(x.min()),
           "max": float(x.max()), "n_seeds": int(x.size), "confidence": confidence, "ci": None}
    if x.size >= 2 and np.ptp(x) > 0:
        ci = stats.bootstrap((x,), np.mean, confidence_level=confidence, n_resamples=9999, method="percentile",
                             rng=np.random.default_rng(seed)).confidence_interval
        out["ci"] = [float(ci.low), float(ci.high)]
    elif x.size >= 2:
        out["ci"] = [float(x[0]), float(x[0])]
    return out


def summary_table(records: list[dict]) -> tuple[dict, str]:
    """summary.json data and summary.md text across the seeds' run records: the per-seed
    table, then the mean, IQM and a bootstrap interval of the mean across seeds
    (:func:`seed_statistics`); for a race, how often each candidate won and the env steps the
    race spent before one was left."""
    rows = []
    for r in records:
        e = r["evaluation"]
        race = r.get("race")
        rows.append({"seed": r["config"]["seed"], "mean_return": e["mean_return"], "std_return": e["std_return"],
                     "episodes": e["episodes"], "samples": r["samples"], "final_model": r["final_model"],
                     "selected_counts": r["selected_counts"], "stop_reason": r["stop_reason"],
                     "wall_s": r["wall_s"],
                     **({"race_decided_at_env_steps": race["decided_at_env_steps"]} if race else {})})
    means = np.array([r["mean_return"] for r in rows])
    stat = seed_statistics(means)
    data = {"env": records[0]["env"], "config": {**records[0]["config"], "seed": None},
            "seeds": [r["seed"] for r in rows], "rows": rows,
            "across_seeds": {"mean_of_means": stat["mean"], "iqm": stat["iqm"], "bootstrap_ci": stat["ci"],
                             "confidence": stat["confidence"], "min_mean": stat["min"], "max_mean": stat["max"],
                             "max_samples": max(r["samples"] for r in rows)}}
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
    ci = (f"; {100 * a['confidence']:.0f} % bootstrap interval of the mean {a['bootstrap_ci'][0]:.1f} to "
          f"{a['bootstrap_ci'][1]:.1f}" if a["bootstrap_ci"] else "")
    lines += ["", f"Across seeds: mean of means {a['mean_of_means']:.1f}, IQM {a['iqm']:.1f}{ci}; lowest "
              f"{a['min_mean']:.1f}, highest {a['max_mean']:.1f}; at most {a['max_samples']} env steps.", ""]
    races = [r.get("race") for r in records]
    if all(races):
        won = {}
        for rc in races:
            won[rc["winner"]] = won.get(rc["winner"], 0) + 1
        spent = [rc["decided_at_env_steps"] for rc in races]
        data["race"] = {"winners": won, "decided_at_env_steps": spent}
        lines += [f"Race: won by {', '.join(f'{k} ({v} of {len(races)})' for k, v in won.items())}; one candidate "
                  f"left after {', '.join(str(v) if v >= 0 else 'never' for v in spent)} env steps.", ""]
    return data, "\n".join(lines)


#: The most seeds of one sweep (``wlps run --seeds``).
MAX_SEEDS = 100_000


def parse_seeds(text: str) -> tuple:
    """'0-4' -> (0, 1, 2, 3, 4); '0,3,7' -> (0, 3, 7) (:func:`wlps._validation.parse_int_list`,
    at most ``MAX_SEEDS``: each is a whole run)."""
    from .._validation import parse_int_list

    return parse_int_list("seeds", text, example="0-4", list_example="0,3,7", limit=MAX_SEEDS,
                          limit_why=" for a sweep (each is a whole run)")


# ------------------------------------------------------------------------ files of a run
def write_run(res: GymRunResult, folder) -> list:
    """Write run.json, policy.json and run.png of one run into ``folder``; return the paths.
    The figure is drawn from the saved run.json."""
    from ..plotting import plot_gym_run
    from ..store import read_json, write_json

    folder = Path(folder)
    run = write_json(folder / "run.json", run_record(res))
    pol = save_policy(folder / "policy.json", res.model, res.params, env=res.config.env,
                      model_name=res.model_name, evaluation=res.evaluation.to_dict() | {"returns": None},
                      **({"env_kwargs": res.config.env_kwargs} if res.config.env_kwargs else {}))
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
