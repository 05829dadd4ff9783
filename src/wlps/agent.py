r"""The public estimator: an env in, then ``learn`` / ``predict`` / ``save`` / ``load`` / ``evaluate``.

>>> from wlps import Agent
>>> agent = Agent("CartPole-v1", seed=0).learn(48_000)   # doctest: +SKIP
>>> agent.save("cartpole.json")                           # doctest: +SKIP
>>> agent = Agent.load("cartpole.json")                   # doctest: +SKIP
>>> agent.evaluate(episodes=100).mean                     # doctest: +SKIP
500.0
>>> action, _ = agent.predict(obs)                        # doctest: +SKIP

:class:`Agent` is named for what it is to a user, the thing that acts and learns (Stable-Baselines3's
``model``, scikit-learn's estimator); ``wlps.WLPS`` is Algorithm 1's search class, which
``Agent`` runs inside the selection of Algorithm 2. One ``Agent`` trains WLPS with model
selection exactly as ``wlps run`` does: the two build the same
:class:`~wlps.training.trainer.TrainingRun` (the first batch of the zero policy, the candidate
models fitted on its states, a :class:`~wlps.search.race.Race` of
:class:`~wlps.search.selecting.SelectingWLPS` searches in action space, or of
:class:`~wlps.search.parameter.ParameterWLPS` searches in parameter space, one driver loop), so
``Agent(id, seed=s).learn(iterations * samples)`` gives the parameters and records of ``wlps run
--env id --seed s`` bit for bit (with the task's ``iterations`` and ``samples``); a single ``wlps
run`` of WLPS is in fact :meth:`Agent.from_config` of its config, learned and evaluated.
``learn`` never evaluates: :meth:`Agent.evaluate` does, apart.
"""

from __future__ import annotations

import copy
import math
import sys
from pathlib import Path

import numpy as np

from ._validation import Interval, OneOf, ParameterError, ParameterTypeError, ShapeError, WlpsError, check, check_kwargs

__all__ = ["Agent", "NotTrainedError", "register_feature_map"]

#: The format of :meth:`Agent.save` files.
AGENT_FORMAT = "wlps.agent/1"

#: The sampler streams of a search started from a policy (after :meth:`Agent.load` or
#: :meth:`Agent.close`): ``[seed, _CONTINUE_STREAM, batches before, k]``, apart from a fresh run's.
_CONTINUE_STREAM = 0x636F6E74

#: The random numbers of ``predict(deterministic=False)``: ``default_rng([seed, _PREDICT_STREAM])``.
_PREDICT_STREAM = 0x70726564

#: The planned length of a run whose searches do not depend on it (their only use of it is to stop).
_OPEN = 2**31 - 1

#: The constructor's settings (besides ``env``), with their defaults.
_SETTINGS = {"policy": None, "features": None, "criterion": None, "learner": None, "iterations": None,
             "samples": None, "n_envs": None, "beta": None, "seed": 0, "options": None, "env_kwargs": None,
             "exploration": None}


def register_feature_map(cls):
    """Let :meth:`Agent.save` files (and policy.json) hold the user-defined feature map ``cls``.

    See :func:`wlps.training.policy_files.register_feature_map`: ``cls`` is a frozen dataclass
    subclass of :class:`~wlps.features.maps.FeatureMap` with JSON-valued fields; a file names the
    class, and loading builds it from the class registered under that name in the loading
    process (import the module that registers it first). Returns ``cls`` (a decorator).
    """
    from .training import register_feature_map as register

    return register(cls)


class NotTrainedError(WlpsError, AttributeError):
    """The agent has no policy yet: call :meth:`Agent.learn` or :meth:`Agent.load` first."""


class Agent:
    r"""WLPS with model selection on a Gymnasium task: one estimator, as Stable-Baselines3's.

    The constructor only stores and checks settings (no env is made, no step is taken);
    :meth:`learn` does the work and returns ``self``; learned state ends in ``_``.

    Parameters
    ----------
    env : str, gymnasium.Env, callable or gymnasium.vector.VectorEnv
        - a Gymnasium id (``"CartPole-v1"``; ``"module:Id"`` imports ``module`` first, as
          ``gymnasium.make`` does), made with ``env_kwargs``. Its tuned settings
          (:data:`~wlps.training.defaults.TASK_DEFAULTS`) are the defaults of every
          setting left None;
        - an ``Env`` instance, wrappers included: it is sub-environment 0 of a
          ``gymnasium.vector.SyncVectorEnv`` (``autoreset_mode=SAME_STEP``), and the other
          ``n_envs - 1`` sub-environments, every env of another sampler stream (``criterion="race"``)
          and the env :meth:`evaluate` runs on are ``copy.deepcopy`` of it, taken before the first
          step (so the env must be deep-copyable when ``n_envs > 1``, with a race, or to evaluate;
          pass a factory otherwise). The agent steps the instance itself;
        - a zero-argument factory returning an ``Env``: called ``n_envs`` times per sampler stream,
          and once per :meth:`evaluate`;
        - a ``VectorEnv``: sampled as it is (``n_envs`` is its ``num_envs``); a race of several
          candidates needs one vector env per candidate, so it needs an id or a factory instead.

        An instance, a factory or a vector env trains with the generic defaults of its action
        space (:data:`~wlps.training.defaults.GENERIC`; Discrete actions:
        :data:`~wlps.training.defaults.GENERIC_SOFTMAX`, in parameter space on episodes of the
        env's time limit, or :data:`~wlps.training.defaults.GENERIC_SOFTMAX_ACTION` without one
        and for a vector env), whatever it wraps, and needs no registration. The agent owns the
        envs it steps: :meth:`close` closes them.
    policy : {"auto", "gaussian", "softmax"}, optional
    features : str, optional
        The candidate feature families, e.g. ``"poly:1-2,rbf:16-32"``
        (:func:`~wlps.features.feature_families`).
    criterion : {"ic", "wll", "race"}, optional
        The paper's IC (eq. 12), the WLL, or the race of the candidates on their own returns.
    learner : {"paper", "recommended"}, optional
        The update of the selected model: its weighted MLE (eq. 7), or
        :class:`~wlps.search.proximal.ProximalWLPS`.
    iterations : int, optional
        The planned length in batches, over which the budget-dependent schedules are set: the
        recommended learner's averaging start and ``kl_end`` decay, and a race's confidence bounds
        and deadline. None: the budget of the first :meth:`learn` call. The paper's learner with
        "ic" or "wll" has no such schedule, and then ``iterations`` does nothing.
    samples : int, optional
        Env steps (transitions) per batch, a multiple of ``n_envs``.
    n_envs : int, optional
        Sub-environments of each sampler's vector env.
    beta : float in [0, 1), optional
        The discount of :math:`Q^\beta` (eq. 7).
    seed : int >= 0
        Every random number of training derives from it (the sampler streams, the features' draws).
    options : dict, optional
        Learner options (:data:`~wlps.training.options.OPTIONS`), updating the task's.
    env_kwargs : dict, optional
        Keyword arguments of ``gymnasium.make`` (an id only).
    exploration : {"action", "parameter"}, optional
        Where the search explores: the paper's action noise, or perturbations of a deterministic
        controller's parameters (:class:`~wlps.search.parameter.ParameterWLPS`, one episode of
        the task's time limit per controller). None: the task's, as ``wlps run`` takes it: an
        id's entry, else parameter space for Discrete actions and action space for Box ones. An
        Env or a factory without a time limit (``TimeLimit`` wrapper or spec), and a vector env,
        explore in action space.

    Attributes
    ----------
    config : GymRunConfig
        The resolved settings (the task's defaults, then the given ones).
    policy_ : BoundPolicy
        The learned (or loaded) policy: its model and parameters.
    model_name_ : str
        Its candidate, e.g. ``"poly:1"``.
    result_ : GymRunResult
        What the live search found so far (per-round returns, selected models, env steps, the
        race record); its ``evaluation`` is None (``learn`` never evaluates).
    env_steps_ : int
        Every env step of training so far (autoreset steps included), across searches.
    observation_shape_ : tuple
    action_space_ : gymnasium.spaces.Space
        What :meth:`predict` takes and gives.

    Notes
    -----
    Continuing. ``learn(a).learn(b)`` continues the live search (the same race, samplers and
    envs) and gives bit for bit the parameters and records of one ``learn(a + b)`` when ``a`` and
    ``b`` are multiples of ``samples`` (with budget-dependent schedules: when ``iterations`` is
    given and covers ``a + b``; past the plan, ``learn`` refuses). A save file holds the policy,
    the settings and the training records, not the live search: the env's physics state, the
    vector envs' and samplers' random generators and autoreset state cannot be saved in general
    (an arbitrary ``Env`` is not serializable without pickle). So :meth:`load` gives an agent
    that predicts and evaluates, and whose ``learn`` starts a *new* search from the loaded
    policy: its first batch is drawn with that policy (with its exploration noise; in parameter
    space, its controller's episodes, and the search distribution starts at its parameters), the
    loaded model is the one candidate, and the sampler streams are
    ``default_rng([seed, 0x636F6E74, batches before, k])``. :meth:`close` does the same in
    process.
    """

    def __init__(self, env, *, policy=None, features=None, criterion=None, learner=None, iterations=None,
                 samples=None, n_envs=None, beta=None, seed=0, options=None, env_kwargs=None, exploration=None,
                 **kwargs):
        check_kwargs("Agent", kwargs, list(_SETTINGS))
        given = {"policy": policy, "features": features, "criterion": criterion, "learner": learner,
                 "iterations": iterations, "samples": samples, "n_envs": n_envs, "beta": beta, "seed": seed,
                 "options": options, "env_kwargs": env_kwargs, "exploration": exploration}
        self._source, self._label = _classify(env)
        self.env = env
        for k, v in given.items():
            setattr(self, k, v)
        self._config = self._resolve(given)
        self._reset_state()

    # ------------------------------------------------------------------ settings
    def _resolve(self, given):
        from .training import GymRunConfig

        if given["options"] is not None and not isinstance(given["options"], dict):
            raise ParameterTypeError(f"options must be a dict of learner options, e.g. {{'kappa': 2.0}}; "
                                     f"got {given['options']!r}.")
        if given["env_kwargs"] is not None and self._source != "id":
            raise ParameterError("env_kwargs: they are passed to gymnasium.make, for an env given as an id; "
                                 "make the Env with them instead, or pass its id.")
        n_envs = given["n_envs"]
        if self._source == "vector":
            if n_envs is not None and n_envs != self.env.num_envs:
                raise ParameterError(f"n_envs: the vector env has {self.env.num_envs} sub-environments; got "
                                     f"n_envs={n_envs}. Drop n_envs, or pass a vector env of {n_envs}.")
            n_envs = self.env.num_envs
        exploration = given["exploration"]
        if exploration is not None:
            check("exploration", exploration, OneOf(("action", "parameter")))
        spaces, self._horizon = self._spaces()
        if exploration == "parameter":
            self._time_limit()  # a one-line error for an env that cannot explore in parameter space
        fields = {k: v for k, v in given.items()
                  if k not in ("n_envs", "seed", "options", "env_kwargs", "exploration")}
        cfg = GymRunConfig.for_task(self._label, spaces=spaces, episode_steps=self._horizon, **fields, n_envs=n_envs,
                                    seed=given["seed"], options=dict(given["options"] or {}),
                                    exploration=exploration, env_kwargs=given["env_kwargs"])
        return cfg

    def _spaces(self):
        """``((observation_space, action_space), time limit)`` of an env not given as an id (for
        the generic defaults of its policy kind, the candidates its batches identify, and a
        parameter-space run's episodes: :func:`~wlps.training.evaluation.time_limit`, None
        without one); ``(None, None)`` for an id (its entry, spaces and time limit decide). A
        factory is called once to read them; a vector env's time limit is not read (a race of
        several candidates needs other vector envs than the one given, so it explores in
        action space)."""
        from .training import time_limit

        if self._source == "instance":
            return (self.env.observation_space, self.env.action_space), time_limit(self.env)
        if self._source == "vector":
            return (self.env.single_observation_space, self.env.single_action_space), None
        if self._source == "factory":
            env = _checked(self.env(), "the env factory")
            try:
                return (env.observation_space, env.action_space), time_limit(env)
            finally:
                env.close()
        return None, None

    @property
    def config(self):
        """The resolved settings, a :class:`~wlps.training.config.GymRunConfig`."""
        return self._config

    def _reset_state(self):
        self._run = None              # the live TrainingRun
        self._run_target = 0          # batches asked of it so far
        self._run_planned = None
        self._start = None            # (model, params, name) a new search starts from
        self._batches_before = 0      # batches of earlier searches (a loaded file's, closed runs')
        self._steps_before = 0
        self._template = None         # a pristine copy of an Env instance
        self._predict_rng = None
        self._planned_by_config = False  # from_config: the run is planned over config.iterations

    def _schedules_depend_on_budget(self) -> bool:
        return self._config.learner == "recommended" or self._config.criterion == "race"

    # ------------------------------------------------------------------ envs
    def _time_limit(self):
        """A parameter-space run's episode length for an env not given as an id (None for an id),
        or a one-line error for an env that cannot explore in parameter space."""
        if self._source == "id":
            return None
        if self._source == "vector":
            raise ParameterError("exploration: a vector env given as it is explores in action space (a parameter-"
                                 "space race needs a vector env per candidate); pass an id, an Env or a factory.")
        if getattr(self, "_horizon", None) is None:  # after load: read from the env given
            self._horizon = self._spaces()[1]
        if self._horizon is None:
            raise ParameterError(f"exploration: parameter space plays one episode of the env's time limit per "
                                 f"controller, and {self._label} has none (no TimeLimit, no spec); wrap it in "
                                 f"gymnasium.wrappers.TimeLimit, or pass exploration='action'.")
        return self._horizon

    def _single_env(self):
        """A fresh single env like the training one (caller closes it)."""
        import gymnasium as gym

        from .training import registered_id

        if self._source == "id":
            return gym.make(registered_id(self._config.env), **self._config.env_kwargs)
        if self._source == "factory":
            return _checked(self.env(), "the env factory")
        if self._source == "instance":
            return self._copy_instance()
        if self._source == "vector":
            spec = getattr(self.env, "spec", None)
            if spec is not None and getattr(spec, "id", None):
                return gym.make(spec.id)
            raise ParameterError("evaluate: the agent was given a vector env without a spec; pass "
                                 "env=<an Env> (or an id) to evaluate on.")
        raise ParameterError("the agent has no env (loaded from a file without an id); pass env= to "
                             "Agent.load, or env= to evaluate.")

    def _copy_instance(self):
        if self._template is None:
            self._template = _deepcopy(self.env)
        return _deepcopy(self._template)

    def _vector_env(self, k: int):
        """The vector env of sampler stream ``k`` (for an instance, a factory or a vector env)."""
        from gymnasium.vector import AutoresetMode, SyncVectorEnv

        n = self._config.n_envs
        if self._source == "vector":
            if k:
                raise ParameterError("criterion race: each candidate samples its own vector env, so a race "
                                     "of several candidates needs an id or a factory, not one VectorEnv.")
            return self.env
        if self._source == "factory":
            envs = [_checked(self.env(), "the env factory") for _ in range(n)]
        else:
            if self._template is None:
                self._template = _deepcopy(self.env)
            envs = ([self.env] if k == 0 else []) + [_deepcopy(self._template) for _ in range(n - (k == 0))]
        return SyncVectorEnv([(lambda e=e: e) for e in envs], autoreset_mode=AutoresetMode.SAME_STEP, copy=False)

    def _probe_env(self):
        """The env of a race's deadline probe (option ``race_probe``), for an instance or a
        factory (a VectorEnv races one candidate only, which is never probed)."""
        if self._source == "factory":
            return _checked(self.env(), "the env factory")
        if self._source == "instance":
            if self._template is None:
                self._template = _deepcopy(self.env)
            return _deepcopy(self._template)
        raise ParameterError("criterion race: each candidate samples its own vector env, so a race of "
                             "several candidates needs an id or a factory, not one VectorEnv.")

    # ------------------------------------------------------------------ learning
    def learn(self, total_env_steps: int, progress=False) -> "Agent":
        """Train for ``total_env_steps`` more env steps; return ``self``.

        Runs ``ceil(total_env_steps / samples)`` more batches of ``samples`` transitions (the first
        call's first batch is the zero policy's, which also fits the candidates' features). The
        env steps counted in ``env_steps_`` can exceed the transitions by the reset steps of a
        NEXT_STEP vector env (CartPole's native one). A race's round takes one batch per
        surviving candidate and is never split, so it may end past the budget.

        A second call continues the live search (class Notes): ``learn(a).learn(b)`` equals
        ``learn(a + b)`` bit for bit when ``a`` and ``b`` are multiples of ``samples``. Evaluation
        is not part of learning: call :meth:`evaluate`.

        Parameters
        ----------
        total_env_steps : int >= 1
        progress : bool or callable
            True prints the batches done to stderr; a callable is called as ``progress(k)``
            after every round with its number of batches.
        """
        from .training import TrainingRun
        from .training.options import _check_features

        if isinstance(total_env_steps, bool) or not isinstance(total_env_steps, (int, np.integer)):
            raise ParameterTypeError(f"total_env_steps must be an integer number of env steps, e.g. 48_000; "
                                     f"got {total_env_steps!r}.")
        check("total_env_steps", int(total_env_steps), Interval(1, None, integer=True), "Use e.g. 48_000.")
        cfg = self._config
        if self._source is None:
            raise ParameterError("learn: the agent was loaded without an env and the file names none; pass "
                                 "env= to Agent.load.")
        n = math.ceil(int(total_env_steps) / cfg.samples)
        target = self._run_target + n
        if self._run is not None and self._run_planned != _OPEN and target > self._run_planned:
            raise ParameterError(
                f"learn: the schedules of this run (learner {cfg.learner!r}, criterion {cfg.criterion!r}) are "
                f"planned over {self._run_planned} batches of {cfg.samples} steps, and {target} are asked in all; "
                f"pass iterations={target} (or more) to Agent to plan it so long, or close() to start a new "
                f"search from the current policy.")
        if self._source == "vector" and cfg.criterion == "race" and _check_features(cfg.features) > 1:
            raise ParameterError("criterion race: each candidate samples its own vector env, so a race of "
                                 "several candidates needs an id or a factory, not one VectorEnv.")
        report = _progress(progress, target)
        if self._run is None:
            planned = _OPEN
            if self._schedules_depend_on_budget() or self._planned_by_config:
                planned = n if self.iterations is None else int(self.iterations) - self._batches_before
                if target > planned:
                    raise ParameterError(
                        f"learn: {target} batches asked, but iterations={self.iterations} plans the run's "
                        f"schedules over {planned} (after {self._batches_before} earlier ones); pass "
                        f"iterations={target + self._batches_before} or more to Agent.")
            env0 = make = make_probe = None
            if self._source != "id":
                env0 = self._vector_env(0)
                make = lambda k: env0 if k == 0 else self._vector_env(k)  # noqa: E731
                make_probe = self._probe_env
            stream = () if self._start is None else (_CONTINUE_STREAM, self._batches_before)
            self._run = TrainingRun(cfg, env=env0, make_envs=make, max_batches=planned, start=self._start,
                                    stream=stream, progress=report, make_probe_env=make_probe,
                                    horizon=self._time_limit() if cfg.exploration == "parameter" else None)
            self._run_planned = planned
        self._run.advance(target, report)
        self._run_target = target
        self._read_run()
        if report is not None and hasattr(report, "close"):
            report.close()
        return self

    def _read_run(self):
        run = self._run
        self.result_ = run.result()
        self.policy_ = self.result_.policy()
        self.model_name_ = self.result_.model_name
        self.env_steps_ = self._steps_before + run.env_steps
        self.observation_shape_ = tuple(run.observation_space.shape)
        self.action_space_ = run.action_space

    def close(self) -> None:
        """Close the envs of the live search and drop it (the policy stays). A later
        :meth:`learn` starts a new search from the current policy, as after :meth:`load`."""
        if self._run is None:
            return
        run, self._run = self._run, None
        run.close()
        self._batches_before += run.batches
        self._steps_before += run.env_steps
        if getattr(self, "policy_", None) is not None:  # None if the first learn was interrupted
            self._start = (self.policy_.model, np.asarray(self.policy_.params), self.model_name_)
        self._run_target, self._run_planned = 0, None

    # ------------------------------------------------------------------ acting
    def _policy(self):
        p = getattr(self, "policy_", None)
        if p is None:
            raise NotTrainedError("the agent has no policy yet; call learn(total_env_steps) or Agent.load(path).")
        return p

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The policy's action for one observation, or actions for a batch (Stable-Baselines3's signature).

        Parameters
        ----------
        observation : array_like, ``observation_shape_`` or ``(n, *observation_shape_)``
        state, episode_start
            Unused (the policy has no memory); ``state`` is returned as given.
        deterministic : bool
            True: the Gaussian's mean, or the softmax's most probable action (what
            :meth:`evaluate` acts with). False: a draw of the policy, from
            ``default_rng([seed, 0x70726564])`` (one generator per agent, continued across calls).

        Returns
        -------
        actions : ndarray
            Discrete: an integer per observation, shape () or (n,); Box: shape
            ``action_space_.shape`` or ``(n, *shape)``, clipped to the space's finite bounds as
            the samplers and :meth:`evaluate` do. One observation gets bit for bit the action
            :meth:`evaluate` takes on it; a batch is one matrix product, whose rounding may
            differ from row-by-row products in the last bits.
        state : the given ``state``
        """
        from .rollout import action_clip

        pol = self._policy()
        shape = self.observation_shape_
        x = np.asarray(observation, dtype=float)
        if x.shape == shape:
            single, X = True, x.reshape(1, -1)
        elif x.ndim == len(shape) + 1 and x.shape[1:] == shape:
            single, X = False, x.reshape(x.shape[0], -1)
        else:
            dims = ", ".join(map(str, shape))
            raise ShapeError(f"observation must have the observation shape {shape} or (n, {dims}) for a batch; "
                             f"got shape {x.shape}.")
        model, discrete = pol.model, hasattr(pol.model, "n_actions")
        if not deterministic and self._predict_rng is None:
            self._predict_rng = np.random.default_rng([self._config.seed, _PREDICT_STREAM])
        if discrete:
            u = pol.greedy(X) if deterministic else model.sample(pol.params, X, self._predict_rng)
            u = np.asarray(u, dtype=np.int64)
        else:
            u = pol.mean(X) if deterministic else model.sample(pol.params, X, self._predict_rng)
            u = np.asarray(u, dtype=float).reshape((X.shape[0],) + tuple(self.action_space_.shape))
            clip = action_clip(self.action_space_)
            u = clip(u) if clip else u
        return (u[0] if single else u), state

    def evaluate(self, env=None, episodes: int = 100, seed: int = 0, *, stochastic: bool = False,
                 max_steps: int | None = None):
        """Seeded evaluation episodes of the policy (:func:`~wlps.training.evaluation.evaluate`).

        ``env``: an id or an ``Env`` (None: a fresh env like the training one: the id made again,
        a factory's new env, or a copy of the instance). Deterministic actions by default, the
        ones :meth:`predict` gives. ``max_steps`` ends an episode after that many steps (an env
        with no time limit whose episodes do not end on their own needs it).
        Returns an :class:`~wlps.training.evaluation.Evaluation`; its steps are never counted in
        ``env_steps_``, and the live search is not touched.
        """
        import gymnasium as gym

        from .training import evaluate, registered_id
        from .rollout import check_spaces

        pol = self._policy()
        if env is None:
            made = self._single_env()
        elif isinstance(env, str):
            made = gym.make(registered_id(env))
        elif isinstance(env, gym.Env):
            made = None
        else:
            raise ParameterTypeError(f"env must be a Gymnasium id or a gymnasium.Env to evaluate on; got "
                                     f"{type(env).__name__}.")
        target = env if made is None else made
        try:
            check_spaces(target, pol.model, "Agent.evaluate")
            return evaluate(pol, target, episodes, seed, stochastic=stochastic, max_steps=max_steps)
        finally:
            if made is not None:
                made.close()

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Write the agent as JSON (atomically): its policy (policy.json's model and parameters),
        settings, resolved config, env id (None when the env was not given as an id: then
        :meth:`load` needs ``env=`` to train or evaluate), spaces and training records. No
        pickle: loading never executes code from the file. The live search is not saved (class
        Notes). Returns the path."""
        from . import __version__
        from .training import policy_to_dict
        from .store import write_json

        pol = self._policy()
        cfg = self._config
        res = getattr(self, "result_", None)
        data = {
            "format": AGENT_FORMAT, "wlps_version": __version__,
            "env": cfg.env if self._source == "id" else None,
            "env_note": (None if self._source == "id" else
                         f"the agent was given {self._label}; Agent.load(path, env=...) needs it to train or "
                         f"evaluate"),
            "settings": {k: getattr(self, k) for k in _SETTINGS},
            "config": cfg.to_dict(),
            "policy": policy_to_dict(pol.model, pol.params, model_name=self.model_name_),
            "observation_shape": list(self.observation_shape_),
            "action_space": _space_to_dict(self.action_space_),
            "training": {
                "env_steps": int(self.env_steps_),
                "batches": int(self._batches_before + (self._run.batches if self._run is not None else 0)),
                "continue": "learn() after load starts a new search from this policy (the live search, its "
                            "envs and random generators are not saved)",
                **({"stop_reason": res.stop_reason, "candidates": list(res.names),
                    "round_env_steps": res.env_steps.tolist(), "round_returns": res.returns.tolist(),
                    "round_selected": res.winners.tolist()} if res is not None else {}),
            },
        }
        return write_json(Path(path), data)

    @classmethod
    def load(cls, path, env=None) -> "Agent":
        """The agent saved by :meth:`save`: it predicts and evaluates at once; its ``learn``
        starts a new search from the loaded policy (class Notes).

        ``env``: the env to train and evaluate on (any form the constructor takes); None uses the
        file's env id (none when the saved agent was given an Env, a factory or a vector env:
        it then predicts, and needs ``env`` to learn or evaluate). The config is the saved one
        (not recomputed from the task's current defaults). User-defined feature maps must be
        registered (:func:`register_feature_map`) before the load.
        """
        from .training import GymRunConfig, policy_from_dict, read_policy_file

        if not Path(path).is_file():
            raise ParameterError(f"agent: no file {path}; pass a file that Agent.save wrote.")
        data = read_policy_file(path)  # size, UTF-8, constants and nesting checked (one line each)
        if not isinstance(data, dict) or data.get("format") != AGENT_FORMAT:
            got = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ParameterError(f"agent: not a wlps agent file (format {got!r}, expected {AGENT_FORMAT!r}); "
                                 f"pass a file that Agent.save wrote (wlps eval reads policy.json files).")
        try:
            settings, config = dict(data["settings"]), dict(data["config"])
            pol = policy_from_dict(data["policy"])
            obs_shape = tuple(int(v) for v in data["observation_shape"])
            act = _space_from_dict(data["action_space"])
            training = dict(data["training"])
        except (KeyError, TypeError, ValueError) as e:
            raise ParameterError(f"agent: {path} is incomplete or malformed ({type(e).__name__}: {e}).") from None
        self = cls.__new__(cls)
        if env is None:
            env = data.get("env")
        self._source, self._label = _classify(env) if env is not None else (None, config["env"])
        self.env = env
        for k in _SETTINGS:
            setattr(self, k, settings.get(k))
        if self._source == "id":
            config["env"] = env
        else:
            config["env"], config["env_kwargs"] = self._label, {}
            self.env_kwargs = None
        if self._source == "vector" and env.num_envs != config["n_envs"]:
            raise ParameterError(f"env: the saved agent samples {config['n_envs']} sub-environments; the vector "
                                 f"env has {env.num_envs}. Pass a vector env of {config['n_envs']}.")
        self._config = GymRunConfig.from_dict(config)
        self._reset_state()
        self.policy_, self.model_name_ = pol, data["policy"].get("model_name", "loaded")
        self.observation_shape_, self.action_space_ = obs_shape, act
        self.env_steps_ = self._steps_before = int(training.get("env_steps", 0))
        self._batches_before = int(training.get("batches", 0))
        self._start = (pol.model, np.asarray(pol.params), self.model_name_)
        return self

    @classmethod
    def from_config(cls, config) -> "Agent":
        """The agent of a resolved :class:`~wlps.training.config.GymRunConfig` whose env is an id,
        taken as it is (not resolved again from the task's defaults): how ``wlps run`` builds
        its agent. WLPS only (either exploration); a baseline run is :func:`wlps.training.train`
        of the config."""
        from .training import GymRunConfig

        if not isinstance(config, GymRunConfig):
            raise ParameterTypeError(f"config must be a wlps.training.GymRunConfig; got {type(config).__name__}.")
        if config.baseline is not None:
            raise ParameterError("config: an Agent trains WLPS; train a baseline with wlps.training.train(config).")
        self = cls.__new__(cls)
        self._source, self._label = _classify(config.env)
        self.env = config.env
        for k in _SETTINGS:
            setattr(self, k, getattr(config, k))
        self._config = config
        self._reset_state()
        self._planned_by_config = True  # it stops at max_iter, as wlps.training.train does
        return self

    def __repr__(self) -> str:
        c = self._config
        return (f"Agent({self._label!r}, policy={c.policy!r}, features={c.features!r}, criterion={c.criterion!r}, "
                f"learner={c.learner!r}, samples={c.samples}, n_envs={c.n_envs}, seed={c.seed})")


# ---------------------------------------------------------------------- helpers
def _classify(env):
    """``(source, label)``: how the agent makes its envs, and the name its config carries."""
    if isinstance(env, str):
        if not env:
            raise ParameterTypeError("env must be a Gymnasium id such as 'CartPole-v1'; got ''.")
        return "id", env
    import gymnasium as gym
    from gymnasium.vector import VectorEnv

    if isinstance(env, VectorEnv):
        return "vector", f"a vector env ({type(env).__name__})"
    if isinstance(env, gym.Env):
        return "instance", f"an Env instance ({type(env.unwrapped).__name__})"
    if callable(env):
        return "factory", f"an env factory ({getattr(env, '__qualname__', type(env).__name__)})"
    raise ParameterTypeError(f"env must be a Gymnasium id such as 'CartPole-v1', a gymnasium.Env, a zero-argument "
                             f"callable returning one, or a gymnasium.vector.VectorEnv; got {type(env).__name__}.")


def _checked(env, where):
    import gymnasium as gym

    if not isinstance(env, gym.Env):
        raise ParameterTypeError(f"env: {where} must return a gymnasium.Env; it returned {type(env).__name__}.")
    return env


def _deepcopy(env):
    try:
        return copy.deepcopy(env)
    except Exception as e:  # noqa: BLE001 - any failure to copy has the same fix
        raise ParameterTypeError(f"env: the Env instance cannot be deep-copied ({type(e).__name__}: {e}), which "
                                 "n_envs > 1, a race or evaluate need; pass a zero-argument factory instead.") from None


def _space_to_dict(space) -> dict:
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    low, high = np.asarray(space.low, dtype=float), np.asarray(space.high, dtype=float)
    fin = lambda a: [float(v) if np.isfinite(v) else None for v in a.ravel()]  # noqa: E731
    return {"type": "Box", "shape": list(space.shape), "low": fin(low), "high": fin(high),
            "dtype": str(np.dtype(space.dtype))}


def _space_from_dict(d: dict):
    from gymnasium import spaces

    if d["type"] == "Discrete":
        return spaces.Discrete(int(d["n"]), start=int(d.get("start", 0)))
    if d["type"] != "Box":
        raise ValueError(f"unknown action space type {d['type']!r}")
    shape, dtype = tuple(int(v) for v in d["shape"]), np.dtype(d["dtype"])
    low = np.array([-np.inf if v is None else v for v in d["low"]], dtype=dtype).reshape(shape)
    high = np.array([np.inf if v is None else v for v in d["high"]], dtype=dtype).reshape(shape)
    return spaces.Box(low, high, shape=shape, dtype=dtype)


class _StderrProgress:
    """``progress=True``: batches done of the call's target, on one stderr line."""

    def __init__(self, total):
        self.total, self.done = total, 0

    def __call__(self, k=1):
        self.done += k
        print(f"\rwlps Agent.learn: {self.done} batches (target {self.total})", end="", file=sys.stderr,
              flush=True)

    def close(self):
        print(file=sys.stderr)


def _progress(progress, total):
    if progress is False or progress is None:
        return None
    if progress is True:
        return _StderrProgress(total)
    if callable(progress):
        return progress
    raise ParameterTypeError(f"progress must be a bool or a callable progress(k); got {type(progress).__name__}.")
