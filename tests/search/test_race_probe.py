"""The race's deadline probe (option ``race_probe``): at the deadline the survivors are scored by
episodes of their deterministic policy, whose steps count in the run's samples and come out of
its budget.

References. Stub searches whose training returns are N(mu_k, 1) and whose probe returns are
N(nu_k, 1), so that the two orders disagree: the kept candidate is the brute-force reading of the
deadline rule on the recorded probe scores, its tolerance the larger of the probe's and the
training window's SE. Env steps counted at ``VectorEnv.step`` and at the
probe env's ``step``; the probe's returns recomputed by :func:`~wlps.training.evaluate` from the
parameters it was handed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wlps import training as gr
from wlps._validation import ParameterError
from wlps.search.driver import drive
from wlps.search.race import Race, one_se_choice
from wlps.training import trainer
from wlps.training.evaluation import PROBE_STREAM, evaluate

from test_race import SHARED_STEPS, _batch, _count_env_steps, _GaussianReturns, _Stub  # tests/search/test_race.py


class _Probe:
    """Probe returns N(nu_k, sd^2), ``episodes`` per call, 30-59 env steps per episode."""

    def __init__(self, nu, episodes: int, seed: int, sd: float = 1.0):
        self.nu, self.episodes, self.sd = np.asarray(nu, dtype=float), episodes, sd
        self.rng = np.random.default_rng([seed, 99])
        self.calls = []   # (k, search, returns, steps)

    def __call__(self, k, search):
        r = self.nu[k] + self.sd * self.rng.standard_normal(self.episodes)
        steps = int(self.rng.integers(30, 60, size=self.episodes).sum())
        self.calls.append((k, search, r, steps))
        return r, steps


UNIT = 500  # env steps of the shared batch: the probe's budget unit (a probe of 3 x 3 episodes is one)


def _probed(mu, nu, seed, *, max_batches=30, episodes=4, rule="one-se", sizes=None, deadline=0.35, sigma=1.0,
            probe_sd=1.0):
    probe = _Probe(nu, episodes, seed, probe_sd)
    race = Race([_Stub(max_batches) for _ in mu], max_batches=max_batches, window=2, min_batches=2,
                deadline=deadline, deadline_rule=rule, sizes=sizes, probe=probe)
    race.z = 50.0  # wide bounds: only the deadline decides
    sampler = _GaussianReturns(mu, sigma, 10, seed)
    race.tell_shared(_batch(np.zeros(3), UNIT))
    drive(race, sampler)
    return race, sampler, probe


def _tolerance(rec):
    """The one-SE tolerance the deadline used, per candidate, brute force from the record: the
    larger of the probe SE and the training-window SE of the round the deadline decided."""
    r = int(rec.dropped_round[list(rec.dropped_reason).index("deadline")])
    return np.fmax(rec.probe_se, rec.se[r])


@pytest.mark.parametrize("rule", ["one-se", "leader"])
def test_the_deadline_keeps_the_choice_of_the_probe_scores(rule):
    """Training returns rank the candidates 2 > 1 > 0, the deterministic policies 0 > 1 > 2: in
    every race the kept candidate is the rule's choice on the probe's recorded scores, which are
    the probe's own returns; candidate 0 (the most parameters) leads the next by 3, 6 SE of a
    4-episode mean, so it is kept in all 50 races but for a chance of about Phi(-4) each."""
    kept = []
    for seed in range(50):
        race, _, probe = _probed([0.0, 1.0, 2.0], [4.0, 1.0, 0.0], seed, rule=rule, sizes=[3, 2, 1])
        rec = race.record()
        assert len(probe.calls) == 3 and [c[0] for c in probe.calls] == [0, 1, 2]
        assert all(c[1] is race.searches[c[0]] for c in probe.calls)  # handed each survivor's search
        for k, _, r, _ in probe.calls:
            assert rec.probe_mean[k] == pytest.approx(r.mean(), abs=0) and rec.probe_n[k] == r.size
            assert rec.probe_se[k] == pytest.approx(r.std(ddof=1) / math.sqrt(r.size), rel=1e-12)
        if rule == "one-se":
            want = one_se_choice(rec.probe_mean, _tolerance(rec), [3, 2, 1])
        else:
            want = int(np.argmax(rec.probe_mean))
        assert rec.winner == want and rec.dropped_reason.count("deadline") == 2
        kept.append(rec.winner)
    assert kept == [0] * 50


def test_a_probe_difference_the_training_returns_cannot_resolve_is_a_tie():
    """Training returns N(0, 5^2), 20 a window (SE about 1.1); nearly noise-free probe returns
    (SD 0.01). Probe means 0.3 / 0.2 / 0: differences far below the training SE, so the
    simplest (candidate 2) is kept, where the probe's own SE (0.005) would keep the leader, the
    largest; probe means 6 / 0 / 0: 5 training SE ahead, so the leader is kept."""
    for seed in range(20):
        rec = _probed([0.0] * 3, [0.3, 0.2, 0.0], seed, sizes=[3, 2, 1], sigma=5.0, probe_sd=0.01)[0].record()
        assert one_se_choice(rec.probe_mean, rec.probe_se, [3, 2, 1]) == 0  # the probe's SE alone
        assert np.all(rec.se[int(rec.dropped_round[0])] > 0.5)
        assert rec.winner == 2 == one_se_choice(rec.probe_mean, _tolerance(rec), [3, 2, 1])
        rec = _probed([0.0] * 3, [6.0, 0.0, 0.0], seed, sizes=[3, 2, 1], sigma=5.0, probe_sd=0.01)[0].record()
        assert rec.winner == 0


def test_the_probe_steps_count_and_come_out_of_the_budget_in_whole_batches():
    """``env_steps`` is the shared batch, every sampled batch and every probe episode; the
    probe's steps are in its candidates' ``steps``; the race spends ``max_batches`` batches in
    all, ``ceil(probe steps / shared batch's steps)`` of them the probe's (one here)."""
    for seed in range(5):
        race, sampler, probe = _probed([0.0, 0.5, 1.0], [0.0, 0.5, 1.0], seed, max_batches=40, episodes=3)
        rec = race.record()
        probe_steps = sum(c[3] for c in probe.calls)
        assert rec.probe_steps == race.probe_steps == probe_steps > 0
        assert rec.probe_batches == math.ceil(probe_steps / UNIT) == 1
        assert race.env_steps == UNIT + sampler.env_steps + probe_steps
        assert UNIT + rec.steps[-1].sum() == race.env_steps
        assert race.batches == 1 + sampler.calls + rec.probe_batches == 40
        assert race.done and race.stop_reason == "max_iter"
        d = rec.to_dict()["probe"]
        assert d["env_steps"] == probe_steps and d["budget_batches"] == rec.probe_batches


def test_no_probe_runs_when_the_bounds_decide_first_or_one_candidate_races():
    race = Race([_Stub(30) for _ in range(2)], max_batches=30, window=2, min_batches=2, probe=_Probe([0, 0], 2, 0))
    sampler = _GaussianReturns([0.0, 50.0], 1.0, 10, 0)  # 50 SE apart: dropped at the first check
    race.tell_shared(_batch(np.zeros(3), SHARED_STEPS))
    drive(race, sampler)
    rec = race.record()
    assert rec.dropped_reason == ("bounds", "") and not race.probe.calls
    assert rec.probe_mean is None and rec.probe_steps == 0 and rec.to_dict()["probe"] is None
    one, _, probe = _probed([0.0], [0.0], 0)
    assert not probe.calls and one.batches == 30


def test_a_probe_must_be_callable():
    with pytest.raises(ParameterError, match="^probe must be a callable"):
        Race([_Stub(3)], max_batches=3, probe=3)


# ------------------------------------------------------------------ in a run
PROBED = dict(criterion="race", features="poly:1,rbf:8,fourier:8", iterations=12, samples=400, n_envs=2,
              eval_episodes=3, options={"race_probe": 2, "race_deadline": 0.35})


def _recording_probe(monkeypatch):
    seen = []
    call = trainer._DeadlineProbe.__call__

    def recording(self, k, search):
        params = np.asarray(search.result().params, dtype=float).copy()
        r, steps = call(self, k, search)
        seen.append((self.models[k], params, r, steps, self._env))
        return r, steps

    monkeypatch.setattr(trainer._DeadlineProbe, "__call__", recording)
    return seen


@pytest.mark.parametrize("env,extra", [("Pendulum-v1", {}),
                                       ("CartPole-v1", dict(options={**PROBED["options"], "weighting": "exp"}))])
def test_a_run_probes_each_survivor_on_the_probe_stream_and_counts_its_steps(monkeypatch, env, extra):
    """The probe's returns are :func:`evaluate` of each survivor's parameters at the deadline,
    deterministic, on the probe stream with the run's seed (the same episodes for every
    survivor); ``samples`` is every ``VectorEnv.step`` of training plus the probe's env steps;
    the kept candidate is the one-SE rule's on the probe scores."""
    seen = _recording_probe(monkeypatch)
    steps = {"probe": 0}
    count = _count_env_steps(monkeypatch)
    cfg = gr.GymRunConfig.for_task(env, seed=3, **{**PROBED, **extra})
    res = gr.train(cfg)
    rec = res.race
    assert len(seen) == 3 and rec.probe_mean is not None
    for model, params, r, st, probe_env in seen:
        ev = evaluate(model.bind(params), env, 2, 3, stream=PROBE_STREAM)
        np.testing.assert_array_equal(ev.returns, r)
        assert ev.steps == st
        steps["probe"] += st
    assert rec.probe_steps == steps["probe"]
    assert res.samples == count["steps"] + steps["probe"]
    assert res.env_steps[-1] == res.samples and np.all(np.diff(res.env_steps) > 0)
    assert rec.winner == one_se_choice(rec.probe_mean, _tolerance(rec), res.n_params)
    # the sampled batches and the probe's share fill the budget
    assert count["batches"] + rec.probe_batches <= cfg.iterations + 2


def test_the_probe_episodes_are_not_the_evaluation_episodes():
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", **{**PROBED, "iterations": 3})
    res = gr.train(cfg)
    pol = res.policy()
    a = evaluate(pol, "Pendulum-v1", 3, 0, stochastic=True)
    b = evaluate(pol, "Pendulum-v1", 3, 0, stochastic=True, stream=PROBE_STREAM)
    assert not np.array_equal(a.returns, b.returns)


def test_a_probed_race_is_reproducible():
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", seed=5, **PROBED)
    a, b = gr.train(cfg), gr.train(cfg)
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(a.race.probe_mean, b.race.probe_mean)
    assert a.samples == b.samples and a.evaluation.mean == b.evaluation.mean


def test_a_parameter_space_race_probes_its_controllers_means(monkeypatch):
    seen = _recording_probe(monkeypatch)
    count = _count_env_steps(monkeypatch)
    cfg = gr.GymRunConfig.for_task("CartPole-v1", criterion="race", features="poly:1,rbf:8,fourier:8",
                                   iterations=12, samples=2000, seed=1, exploration="parameter",
                                   learner="recommended", n_envs=4, options={"race_probe": 2})
    res = gr.train(cfg)
    assert len(seen) >= 2 and res.race.probe_steps == sum(s[3] for s in seen)
    assert res.samples == count["steps"] + res.race.probe_steps
    for model, params, r, _, _ in seen:
        np.testing.assert_array_equal(evaluate(model.bind(params), "CartPole-v1", 2, 1, stream=PROBE_STREAM).returns, r)


def test_race_probe_is_checked_and_needs_the_race():
    with pytest.raises(ParameterError, match="race_probe"):
        gr.GymRunConfig.for_task("Pendulum-v1", options={"race_probe": -1})
    with pytest.raises(ParameterError, match="race_probe.*--criterion race"):
        gr.GymRunConfig.for_task("Pendulum-v1", criterion="ic", options={"race_probe": 2})


@pytest.mark.parametrize("source", ["instance", "factory"])
def test_an_agent_on_an_env_object_probes_on_a_copy_of_it(source):
    """An Agent given an Env (or a factory) probes on an env of its own made from it, and its
    ``env_steps_`` count the probe's steps: the same run as from the id, bit for bit."""
    import gymnasium as gym

    from wlps import Agent

    kw = dict(criterion="race", features="poly:1,rbf:8", samples=400, n_envs=2, iterations=10,
              options={"race_probe": 2}, seed=2)
    env = gym.make("Pendulum-v1") if source == "instance" else (lambda: gym.make("Pendulum-v1"))
    a, ref = Agent(env, **kw).learn(4000), Agent("Pendulum-v1", **kw).learn(4000)
    assert a.result_.race.probe_steps == ref.result_.race.probe_steps == 800  # 2 x 200 x 2 survivors
    assert a.env_steps_ == ref.env_steps_ == 4000
    np.testing.assert_array_equal(a.result_.params, ref.result_.params)


def test_a_probed_race_sweep_writes_the_single_runs_race_record(tmp_path):
    """A ``--seeds`` sweep stores each race as fixed-shape arrays and rebuilds it: every field of
    the record, the probe's included, comes back as the single run wrote it (a field the arrays
    dropped made the sweep's run.json say ``probe: null`` for a probed race)."""
    import dataclasses

    from wlps.store import read_json, to_jsonable

    cfg = gr.GymRunConfig.for_task("Pendulum-v1", **PROBED)
    gr.run_sweep(gr.SweepConfig(cfg, (0, 1)), tmp_path / "sweep", backend="sequential")
    for s in (0, 1):
        single = gr.train(cfg.with_seed(s))
        saved = read_json(tmp_path / "sweep" / f"seed-{s}" / "run.json")
        assert saved["race"] == to_jsonable(single.race.to_dict())
        assert saved["race"]["probe"] is not None and saved["race"]["probe"]["env_steps"] > 0
    # every RaceRecord field is in the arrays' round trip (a new field fails here until it is)
    arrays = gr.sweeps._race_arrays(single.race, cfg.iterations)
    back = gr.sweeps._race_from_arrays(single.race.names, {k: v[None] for k, v in arrays.items()}, 0,
                                       single.race.deadline_rule)
    for f in dataclasses.fields(single.race):
        a, b = getattr(single.race, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        else:
            assert a == b, f.name
