"""The defaults a task adapts to its spaces: the default candidates a batch identifies, and the
Gaussian's action noise in units of the action range.

References: the parameter counts of the models built from the features (an independent count,
not the formula the guard uses); exact float identities for the variance units.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from gymnasium import spaces

from wlps import training as gr
from wlps._validation import DefaultsAdjustedWarning, ParameterError, UnidentifiedCandidateWarning
from wlps.cli import _one_line_warning
from wlps.features.maps import feature_families, identified_candidates
from wlps.policies import SoftmaxPolicy
from wlps.policies.linear_gaussian import LinearGaussianPolicy
from wlps.training.defaults import CANDIDATES


def _box(d, low=-1.0, high=1.0):
    return spaces.Box(low, high, shape=(d,), dtype=np.float32)


@pytest.mark.parametrize("d_x,d_u,samples", [(3, 1, 18), (4, 2, 60), (5, 3, 150), (2, 4, 50), (6, 1, 33)])
def test_identified_candidates_match_the_models_parameter_counts(d_x, d_u, samples):
    """The guard keeps exactly the candidates whose built model has at most ``samples``
    parameters of the mean (counted on the models, with no column dropped)."""
    X = np.random.default_rng(0).normal(size=(200, d_x))
    spec = "poly:1-3,rbf:8/16,fourier:4"
    fams = feature_families(spec, X, 0, rtol=None)
    counts = {nm: LinearGaussianPolicy(f, d_u=d_u).n_params for nm, f in fams}
    kept, left = identified_candidates(spec, d_x, d_u, samples)
    assert kept == tuple(nm for nm, p in counts.items() if p <= samples)
    assert left == tuple((nm, p) for nm, p in counts.items() if p > samples)
    assert kept and left  # each case exercises both sides of the bound


def test_softmax_counts_its_free_parameters():
    """A softmax over K classes has n_features (K - 1) free parameters (its n_params): on 4
    dimensions and 3 classes, poly:3 has 35 x 2 = 70."""
    from wlps.training.task import identified_default

    X = np.random.default_rng(1).normal(size=(100, 4))
    fams = feature_families("poly:1-3", X, 0, rtol=None)
    n = {nm: SoftmaxPolicy(f, 3).n_params for nm, f in fams}
    assert n["poly:3"] == 70
    spec, left = identified_default("poly:1-3", _box(4), spaces.Discrete(3), "softmax", 69)
    assert spec == ",".join(nm for nm in n if n[nm] <= 69) and left == (("poly:3", 70),)
    assert identified_default("poly:1-3", _box(4), spaces.Discrete(3), "softmax", 70) == ("poly:1-3", ())


def test_a_wide_task_races_the_candidates_its_batches_identify():
    """17 state dimensions, 6 actions (HalfCheetah's sizes), 4000 samples a batch: poly:3 has
    C(20, 3) x 6 = 6840 parameters and is left out, with a warning; the rest are kept."""
    sp = (_box(17, -np.inf, np.inf), _box(6))
    with pytest.warns(DefaultsAdjustedWarning, match=r"poly:3 \(6,840 parameters\)"):
        cfg = gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp)
    assert cfg.features == "poly:1,poly:2,rbf:32,fourier:32"
    assert cfg.criterion == "race" and cfg.samples == 4000


def test_named_candidates_are_kept_with_a_warning_when_a_batch_cannot_identify_them():
    sp = (_box(17, -np.inf, np.inf), _box(6))
    with pytest.warns(UnidentifiedCandidateWarning, match=r"^features: poly:3 \(6,840 parameters\) has more "
                      r"parameters than the 4,000 samples .* use --samples 6840 or more"):
        cfg = gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp, features="poly:1-3")
    assert cfg.features == "poly:1-3"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 6840 samples identify it
        assert gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp, features="poly:3", samples=6840,
                                        n_envs=4).features == "poly:3"


def test_narrow_tasks_are_left_as_they_are():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=(_box(3), _box(1))).features == CANDIDATES
        assert gr.GymRunConfig.for_task("Pendulum-v1").features == CANDIDATES  # made from the id


def test_a_very_wide_task_runs_on_the_families_that_fit():
    """348 state dimensions and 17 actions (Humanoid's sizes): every polynomial is left out, and
    the feature limit, which refused poly:2's 61 075 features of the default set before, is not
    reached; the set that runs passes the config's own checks."""
    sp = (_box(348, -np.inf, np.inf), _box(17, -0.4, 0.4))
    with pytest.warns(DefaultsAdjustedWarning, match=r"poly:1 \(5,933 parameters\)"):
        cfg = gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp)
    assert cfg.features == "rbf:32,fourier:32"


def test_no_identified_candidate_is_a_one_line_error():
    sp = (_box(348, -np.inf, np.inf), _box(17))
    with pytest.raises(ParameterError, match=r"^samples: every default candidate .* use --samples 561 or more"):
        gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp, samples=100, n_envs=4)


def test_the_cli_prints_the_adjustment_on_one_line(capsys):
    shown = []
    show = _one_line_warning("wlps run", lambda *a: shown.append(a))
    show(DefaultsAdjustedWarning("features: left out poly:3"), DefaultsAdjustedWarning, "f.py", 1)
    show(UnidentifiedCandidateWarning("features: poly:3"), UnidentifiedCandidateWarning, "f.py", 2)
    show(UserWarning("other"), UserWarning, "f.py", 3)
    assert capsys.readouterr().err == ("wlps run: warning: features: left out poly:3\n"
                                       "wlps run: warning: features: poly:3\n")
    assert len(shown) == 1 and shown[0][1] is UserWarning  # any other warning is shown as before


def _cfg(**options):
    return gr.GymRunConfig(env="Pendulum-v1", options=options)


def test_variance_in_range_units_is_the_same_share_of_every_range():
    from wlps.training.learners import action_variance

    generic = gr.defaults.GENERIC.options
    cfg = _cfg(**{k: generic[k] for k in ("variance", "variance_floor", "variance_unit", "learn_variance")})
    # Pendulum's [-2, 2]: the former absolute 1.0 and 0.05, bit for bit
    assert action_variance(cfg, spaces.Box(-2.0, 2.0, (1,), np.float32)) == (1.0, 0.05)
    assert action_variance(cfg, spaces.Box(-3.0, 3.0, (1,), np.float32)) == (0.25 * 9, 0.0125 * 9)
    assert action_variance(cfg, _box(3)) == (0.25, 0.0125)
    # half-ranges 1 and 3 (the infinite dimension is not counted): s = 2
    mixed = spaces.Box(np.array([-1.0, 0.0, -np.inf]), np.array([1.0, 6.0, np.inf]), dtype=np.float64)
    assert action_variance(cfg, mixed) == (1.0, 0.05)
    assert action_variance(cfg, _box(2, -np.inf, np.inf)) == (0.25, 0.0125)  # no finite bound: s = 1
    raw = _cfg(variance=0.25, variance_unit="action")
    assert action_variance(raw, spaces.Box(-3.0, 3.0, (1,), np.float32))[0] == 0.25


def test_the_candidates_and_the_first_batch_draw_with_the_scaled_variance():
    from wlps.training.learners import _zero_model, candidate_models

    cfg = _cfg(variance=0.5, variance_floor=0.1, variance_unit="range", learn_variance=True)
    obs, act = _box(3, -np.inf, np.inf), spaces.Box(-3.0, 3.0, (2,), np.float32)
    X = np.random.default_rng(2).normal(size=(50, 3))
    _, models = candidate_models(cfg, X, "gaussian", act)
    assert all(m.variance == 4.5 and m.variance_floor == 0.9 for m in models)
    assert _zero_model(cfg, "gaussian", obs, act).variance == 4.5


def test_variance_unit_is_checked():
    with pytest.raises(ParameterError, match="variance_unit"):
        _cfg(variance_unit="metres")


class _Coin(__import__("gymnasium").Env):
    """A Discrete task with no time limit of its own: guess a coin, reward 1 when right."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), float(action == self.np_random.integers(2)), False, False, {}


def test_a_discrete_task_without_a_time_limit_takes_the_action_space_defaults():
    """GENERIC_SOFTMAX explores in parameter space, one episode per sub-environment, which a task
    whose episodes have no limit cannot give: it takes GENERIC_SOFTMAX_ACTION; registered with
    a limit, it takes GENERIC_SOFTMAX with samples n_envs x the limit."""
    import gymnasium as gym

    from wlps.training.defaults import GENERIC_SOFTMAX, GENERIC_SOFTMAX_ACTION

    gym.register("wlps-test/Coin-v0", entry_point=_Coin)
    gym.register("wlps-test/CoinLimited-v0", entry_point=_Coin, max_episode_steps=30)
    endless = gr.GymRunConfig.for_task("wlps-test/Coin-v0")
    assert (endless.exploration, endless.samples, endless.options) == (
        "action", GENERIC_SOFTMAX_ACTION.samples, GENERIC_SOFTMAX_ACTION.options)
    limited = gr.GymRunConfig.for_task("wlps-test/CoinLimited-v0")
    assert (limited.exploration, limited.samples, limited.options) == (
        "parameter", GENERIC_SOFTMAX.n_envs * 30, GENERIC_SOFTMAX.options)
    given = gr.GymRunConfig.for_task("wlps-test/Coin-v0", env_kwargs={"max_episode_steps": 25})
    assert (given.exploration, given.samples) == ("parameter", GENERIC_SOFTMAX.n_envs * 25)
    # ... and that run takes its episode length from env_kwargs too, one episode per sub-env
    res = gr.train(dataclasses.replace(given, iterations=3, eval_episodes=2, features="poly:1"))
    assert res.samples == 3 * GENERIC_SOFTMAX.n_envs * 25


def test_the_warning_points_at_the_callers_line_through_the_agent():
    """The warning names this file, not a line inside wlps: through ``for_task`` and through
    ``Agent``, which calls it two frames deeper."""
    import gymnasium as gym

    from wlps import Agent

    class Wide(gym.Env):
        observation_space, action_space = _box(17, -np.inf, np.inf), _box(6)

    sp = (_box(17, -np.inf, np.inf), _box(6))
    for build in (lambda: gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp),
                  lambda: Agent(Wide(), seed=0)):
        with pytest.warns(DefaultsAdjustedWarning) as caught:
            build()
        assert [w.filename for w in caught] == [__file__]


def test_a_baseline_on_a_wide_task_searches_the_first_candidate_only():
    """A baseline optimises one model, the first of the task's candidates: on 105 state
    dimensions (Ant's) poly:3 of the default set is past the feature limit, which refused the
    no-flag ``--baseline ars`` run before; only poly:1 is built and checked."""
    sp = (_box(105, -np.inf, np.inf), _box(8))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the action-space guard does not apply to a baseline
        cfg = gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp, baseline="ars")
    assert cfg.features == "poly:1" and cfg.exploration == "action"
    assert gr.GymRunConfig.for_task("NoSuchTask-v0", spaces=sp, baseline="ars", features="rbf:32").features == "rbf:32"
