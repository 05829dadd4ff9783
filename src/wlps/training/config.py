"""The settings of one run (:class:`GymRunConfig`, recorded in run.json): the task's defaults
(:mod:`wlps.training.defaults`) updated by what the caller gives, checked before any env is made."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from .._validation import (
    DefaultsAdjustedWarning,
    UnidentifiedCandidateWarning,
    Interval,
    OneOf,
    ParameterError,
    ParameterTypeError,
    check,
    check_beta,
    check_kwargs,
    caller_stacklevel,
)
from .defaults import GENERIC, TASK_DEFAULTS, defaults_for
from .options import OPTIONS, _check_features, _option, _refuse_unused_options
from .task import _dims, _kind_of, _probe_spaces, episode_length, identified_default, identified_split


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
        from ..policies.linear_gaussian import (
            check_variance_start,  # before any env is made
        )

        for start, floor in (("param_variance", "param_variance_floor"), ("variance", "variance_floor")):
            if floor == "variance_floor" and not _option(self, "learn_variance"):
                continue  # a fixed variance has no floor
            check_variance_start(_option(self, start), _option(self, floor), start, floor, prefix="option ")
        n_candidates = _check_features(self.features)
        if self.exploration == "parameter":
            if self.baseline is not None:
                raise ParameterError("exploration: a baseline explores by its own rule; drop --baseline or "
                                     "--exploration parameter.")
            if n_candidates > 1 and self.criterion != "race":
                raise ParameterError(f"features: a parameter-space run over several candidates races them "
                                     f"(their search distributions are on other spaces, so the IC cannot "
                                     f"compare them); add --criterion race, or name one family:size such as "
                                     f"--features poly:1, not {self.features!r}.")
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
    def for_task(cls, env: str, *, kind: str | None = None, spaces=None, episode_steps: int | None = None,
                 **given) -> "GymRunConfig":
        """The config of ``env``: its :data:`~wlps.training.defaults.TASK_DEFAULTS` entry
        (a task without one: the generic defaults of its policy ``kind``, "softmax" or
        "gaussian", read from the env's action space when not given), then every field of
        ``given`` that is not None (``options`` update the entry's). A ``baseline`` explores by
        its own rule: it runs with ``exploration="action"`` unless ``exploration`` is given (and
        then refused if it is "parameter"), on the first of the entry's candidates unless
        ``features`` is given (a baseline optimises one model). ``exploration="parameter"`` on a task whose entry
        explores in action space searches one model: the first of the entry's candidates
        (``poly:1`` of the generic set) unless ``features`` is given or ``criterion="race"``
        races them all.

        An action-space run on the default candidates (``features`` not given) leaves out a
        candidate whose mean has more parameters than a batch has samples (its weighted MLE is
        not identified: :func:`~wlps.training.task.identified_default`), with a
        :class:`~wlps._validation.DefaultsAdjustedWarning`; the config's ``features`` is the
        set that runs. ``spaces`` ``(observation_space, action_space)`` are the env's when it
        is not made from the id ``env`` (else one env is made to read them; no step is taken),
        and ``episode_steps`` its time limit (else the id's): a parameter-space default plays
        one episode of it per sub-environment, and without one explores in action space.
        """
        if kind is None and given.get("policy") in ("softmax", "gaussian"):
            kind = given["policy"]
        probed = spaces
        if kind is None and probed is None and env not in TASK_DEFAULTS:
            probed = _probe_spaces(env, given.get("env_kwargs"))
        if kind is None and probed is not None and env not in TASK_DEFAULTS:
            kind = _kind_of(probed[1])
        # a baseline explores by its own rule, in action space (module defaults: the action-space entry)
        explores = given.get("exploration") or ("action" if given.get("baseline") is not None else None)
        d = defaults_for(env, kind, explores)
        if d.samples is None and explores != "action":
            H = episode_steps or _episode_length_or_none(env, given.get("env_kwargs"))
            if H is None:  # no time limit: parameter space cannot take one episode per sub-env
                d = defaults_for(env, kind, "action")
            else:
                d = dataclasses.replace(d, samples=(given.get("n_envs") or d.n_envs) * H)
        # every setting of the entry that is a config field (not its provenance: tuning_seeds,
        # note), derived rather than listed, so a new TaskDefaults field cannot be dropped here
        ours = {f.name for f in dataclasses.fields(cls)}
        base = {f.name: getattr(d, f.name) for f in dataclasses.fields(d) if f.name in ours}
        base["options"] = dict(d.options)
        opts = given.pop("options", None) or {}
        if given.get("baseline") is not None and given.get("exploration") is None:
            base["exploration"] = "action"  # a baseline explores by its own rule, not by the task's
        if given.get("features") is None and (
                given.get("baseline") is not None
                or (given.get("exploration") == "parameter" and base["exploration"] != "parameter"
                    and given.get("criterion") != "race")):
            # a baseline, and a parameter-space run not raced, search one model: the first of the
            # task's candidates (so the others are neither built nor held to the feature limits)
            base["features"] = _first_family(base["features"])
        features_given = given.get("features") is not None
        base.update({k: v for k, v in given.items() if v is not None})
        base["options"] = {**base["options"], **opts}
        cfg = cls(env=env, **base)
        _refuse_unused_options(cfg, opts)
        if cfg.exploration == "action" and cfg.baseline is None:
            cfg = _identified(cfg, probed, adjust=not features_given)
        return cfg

    def with_seed(self, seed: int) -> "GymRunConfig":
        return dataclasses.replace(self, seed=int(seed))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GymRunConfig":
        return cls(**d)


def _identified(cfg: GymRunConfig, probed, *, adjust: bool) -> GymRunConfig:
    """``cfg`` on the default candidates its batches identify (:meth:`GymRunConfig.for_task`;
    ``adjust``), or ``cfg`` with an :class:`~wlps._validation.UnidentifiedCandidateWarning` for
    named candidates that a batch cannot identify; unchanged if the env cannot be made here
    (check_task then says why) or every candidate is identified."""
    import warnings

    from gymnasium import spaces as gs

    from ..features.maps import family_sizes

    if probed is None:
        probed = _probe_spaces(cfg.env, cfg.env_kwargs)
    if probed is None or not isinstance(probed[1], (gs.Box, gs.Discrete)):
        return cfg  # check_task refuses the env or its action space, in one line
    obs, act = probed
    kind = cfg.policy if cfg.policy != "auto" else _kind_of(act)
    if not adjust:
        try:  # a spec past the feature limits is refused by check_task, in one line: no warning first
            family_sizes(cfg.features, _dims(obs, act, kind)[0])
        except ParameterError:
            return cfg
        left = identified_split(cfg.features, obs, act, kind, cfg.samples)[1]
        if left:
            largest = int(max(p for _, p in left))
            warnings.warn(f"features: {_listed(left)} "
                          f"{'has' if len(left) == 1 else 'have'} more parameters than the {cfg.samples:,} samples "
                          f"of a batch, so a batch does not identify {'its' if len(left) == 1 else 'their'} "
                          f"weighted MLE; use --samples {largest} or more, or a smaller family",
                          UnidentifiedCandidateWarning, stacklevel=caller_stacklevel())
        return cfg
    spec, left = identified_default(cfg.features, obs, act, kind, cfg.samples)
    if not left:
        return cfg
    warnings.warn(f"features: left out of the default candidates, more parameters than the {cfg.samples:,} "
                  f"samples of a batch: {_listed(left)}; racing {spec} (name --features to choose yourself)",
                  DefaultsAdjustedWarning, stacklevel=caller_stacklevel())
    return dataclasses.replace(cfg, features=spec)


def _listed(left) -> str:
    """``"poly:3 (6,840 parameters), ..."`` of ``((name, n_params), ...)``."""
    return ", ".join(f"{nm} ({p:,} parameters)" if p < 10**12 else f"{nm} (more than 10^12 parameters)"
                     for nm, p in left)


def _episode_length_or_none(env: str, env_kwargs=None) -> int | None:
    """:func:`~wlps.training.task.episode_length`, None if ``env`` has no time limit or is not
    a registered id (check_task then says why, in one line)."""
    try:
        return episode_length(env, env_kwargs)
    except Exception:  # noqa: BLE001 - no time limit, or not an id: the action-space defaults, or check_task's error
        return None


def _first_family(spec: str) -> str:
    """The first family:size of a features spec ('poly:1-3,rbf:32' -> 'poly:1')."""
    head = spec.split(",")[0]
    family, _, sizes = head.partition(":")
    return f"{family}:{sizes.split('-')[0]}" if sizes else head
