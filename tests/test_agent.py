"""The public estimator wlps.Agent: any env form, learn / predict / save / load / evaluate.

Budgets are tiny (a few batches of 100-400 steps): these tests check invariances (a split learn
equals one call, an Env instance equals its factory, the estimator equals ``train``, a saved and
reloaded policy acts the same, ``predict`` acts as ``evaluate``), not returns.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import wlps
from wlps import Agent, FeatureMap, NotTrainedError, ParameterError, ParameterTypeError, ShapeError

SRC = str(Path(wlps.__file__).resolve().parents[1])


class PointMass(gym.Env):
    """A user's env, never registered: ``x' = x + 0.1 clip(u)``, reward ``-(x - target)^2``,
    episodes of 40 steps (truncated); observation ``(x, t / 40)``."""

    def __init__(self, target=0.0):
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)
        self.target = float(target)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 1)), 0
        return self._obs(), {}

    def _obs(self):
        return np.array([self.x, self.t / 40.0])

    def step(self, u):
        self.x += 0.1 * float(np.clip(np.asarray(u).reshape(-1)[0], -1, 1))
        self.t += 1
        return self._obs(), -(self.x - self.target) ** 2, False, self.t >= 40, {}


class Recorder(gym.Wrapper):
    """Records every observation an action was chosen on, and the action the env got."""

    def __init__(self, env):
        super().__init__(env)
        self.obs, self.actions = [], []

    def reset(self, **kwargs):
        o, info = self.env.reset(**kwargs)
        self._last = np.array(o)
        return o, info

    def step(self, action):
        self.obs.append(self._last)
        self.actions.append(np.array(action))
        o, *rest = self.env.step(action)
        self._last = np.array(o)
        return (o, *rest)


def _same_run(a, b):
    ra, rb = a.result_, b.result_
    assert np.array_equal(ra.params, rb.params)
    assert np.array_equal(ra.returns, rb.returns, equal_nan=True)
    assert np.array_equal(ra.winners, rb.winners)
    assert np.array_equal(ra.env_steps, rb.env_steps)
    assert np.array_equal(ra.first_states, rb.first_states)
    assert ra.model_name == rb.model_name and a.env_steps_ == b.env_steps_
    if ra.race is not None:
        assert ra.race.to_dict() == rb.race.to_dict()


# ---------------------------------------------------------------------- the README's ten lines
README = """
from wlps import Agent

agent = Agent("CartPole-v1", samples=400, seed=0).learn(1_200)
agent.save(PATH)
print(agent.evaluate(episodes=5).mean)
"""

README_LOAD = """
from wlps import Agent

agent = Agent.load(PATH)
print(agent.evaluate(episodes=5).mean)
"""


def _python(code, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_readme_lines_train_save_and_reload_in_a_fresh_process(tmp_path):
    path = repr(str(tmp_path / "cartpole.json"))
    assert "experiments" not in README + README_LOAD  # nothing from wlps.experiments
    trained = float(_python(README.replace("PATH", path), tmp_path).split()[-1])
    loaded = float(_python(README_LOAD.replace("PATH", path), tmp_path).split()[-1])
    assert loaded == trained
    saved = json.loads((tmp_path / "cartpole.json").read_text())
    assert saved["env"] == "CartPole-v1" and saved["config"]["samples"] == 400
    assert saved["training"]["batches"] == 3


# ---------------------------------------------------------------------- continuing
@pytest.mark.parametrize("settings", [
    {"features": "poly:1-2", "criterion": "ic"},                                # the paper's IC
    {"features": "poly:1-2", "criterion": "race", "iterations": 8,              # a race: planned
     "options": {"race_min_batches": 1}},
    {"features": "poly:1", "learner": "recommended", "iterations": 5},          # proximal: planned
], ids=["ic", "race", "recommended"])
def test_learn_in_pieces_equals_one_call(settings):
    S = 200
    one = Agent("CartPole-v1", samples=S, seed=3, **settings).learn(5 * S)
    split = Agent("CartPole-v1", samples=S, seed=3, **settings).learn(2 * S).learn(3 * S)
    _same_run(one, split)
    assert one.result_.env_steps.size >= 3


class Counter(gym.Wrapper):
    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


def test_learn_continues_the_live_search_rather_than_replaying_it():
    env = Counter(PointMass())
    agent = Agent(env, samples=80, features="poly:1", criterion="ic", learner="paper", n_envs=1).learn(160)
    assert env.steps == 160
    agent.learn(80)
    assert env.steps == 240 and agent.env_steps_ == 240  # one more batch, stepped in the same env


@pytest.mark.parametrize("settings", [{"criterion": "ic"}, {"criterion": "ic", "learner": "recommended"},
                                      {"criterion": "race"}], ids=["ic", "recommended", "race"])
def test_learn_equals_train_of_the_cli(settings):
    from wlps.training import GymRunConfig, train

    cfg = GymRunConfig.for_task("CartPole-v1", samples=200, iterations=4, features="poly:1-2", seed=1,
                                eval_episodes=1, **settings)
    res = train(cfg)
    agent = Agent("CartPole-v1", samples=200, features="poly:1-2", seed=1, **settings).learn(800)
    assert np.array_equal(agent.result_.params, res.params)
    assert np.array_equal(agent.result_.winners, res.winners)
    assert np.array_equal(agent.result_.returns, res.returns, equal_nan=True)
    assert agent.env_steps_ == res.samples and agent.result_.evaluation is None  # learn never evaluates


# ---------------------------------------------------------------------- parameter space
PARAM_AGENT = dict(exploration="parameter", criterion="race", features="poly:1,rbf:8", learner="recommended",
                   n_envs=4, samples=2000, seed=2)


def test_an_agent_on_an_id_takes_the_exploration_wlps_run_takes():
    """An id's defaults are those of ``wlps run``: parameter space for a Discrete task without an
    entry (Acrobot) and for Swimmer's entry; any other env form explores in action space."""
    from wlps.training import GymRunConfig

    for env_id in ("Acrobot-v1", "Swimmer-v5", "Pendulum-v1"):
        assert Agent(env_id).config == GymRunConfig.for_task(env_id)
    assert Agent("Acrobot-v1").config.exploration == "parameter"
    assert Agent("Acrobot-v1", exploration="action").config == GymRunConfig.for_task("Acrobot-v1",
                                                                                       exploration="action")
    assert Agent(PointMass()).config.exploration == "action"
    inst = Agent(gym.make("Acrobot-v1")).config  # the time limit of its TimeLimit wrapper
    assert (inst.exploration, inst.n_envs, inst.samples) == ("parameter", 4, 4 * 500)
    assert Agent(gym.wrappers.TimeLimit(gym.make("Acrobot-v1").unwrapped, 200)).config.samples == 4 * 200


def test_a_parameter_space_agent_learns_as_train_does_and_in_pieces():
    from wlps.training import GymRunConfig, train

    res = train(GymRunConfig.for_task("CartPole-v1", iterations=5, eval_episodes=1, **PARAM_AGENT))
    one = Agent("CartPole-v1", iterations=5, **PARAM_AGENT).learn(5 * 2000)
    assert np.array_equal(one.result_.params, res.params) and np.array_equal(one.result_.winners, res.winners)
    assert np.array_equal(one.result_.returns, res.returns, equal_nan=True)
    assert one.env_steps_ == res.samples and one.result_.race.to_dict() == res.race.to_dict()
    split = Agent("CartPole-v1", iterations=5, **PARAM_AGENT).learn(2 * 2000).learn(3 * 2000)
    _same_run(one, split)


def test_a_parameter_space_agent_saves_loads_and_continues_from_its_controller(tmp_path):
    agent = Agent("CartPole-v1", **PARAM_AGENT).learn(4 * 2000)
    agent.save(tmp_path / "a.json")
    back = Agent.load(tmp_path / "a.json")
    assert back.config.exploration == "parameter"
    obs = np.random.default_rng(0).normal(size=(5, 4))
    assert np.array_equal(back.predict(obs)[0], agent.predict(obs)[0])
    assert np.array_equal(back.evaluate(episodes=3).returns, agent.evaluate(episodes=3).returns)
    # a new search from the loaded controller: its first batch is that controller's episodes, not
    # learned from, so after it the reported controller is the loaded one exactly
    back.iterations = 6
    back.learn(2000)
    assert np.array_equal(back.policy_.params, agent.policy_.params) and back.model_name_ == agent.model_name_
    assert back.learn(2000).env_steps_ > agent.env_steps_ + 2000


def test_learn_past_a_planned_schedule_is_refused():
    agent = Agent("CartPole-v1", samples=200, features="poly:1", learner="recommended").learn(400)
    with pytest.raises(ParameterError, match=r"iterations=3") as e:
        agent.learn(200)
    assert "\n" not in str(e.value)
    agent.close()  # a new search from the current policy is planned anew
    before = agent.env_steps_
    assert agent.learn(200).env_steps_ > before


# ---------------------------------------------------------------------- files
def test_save_load_round_trip_acts_the_same(tmp_path):
    agent = Agent("Pendulum-v1", samples=200, features="poly:1", learner="paper", seed=2).learn(400)
    agent.save(tmp_path / "a.json")
    back = Agent.load(tmp_path / "a.json")
    X = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    assert np.array_equal(back.predict(X)[0], agent.predict(X)[0])
    assert back.config == agent.config and back.model_name_ == agent.model_name_
    assert back.evaluate(episodes=2).mean == agent.evaluate(episodes=2).mean
    # learn after load starts a new search from the loaded policy: its first ask is that policy
    back.learn(200)
    assert back.env_steps_ == agent.env_steps_ + 200
    assert back.result_.names == (agent.model_name_,) and back.result_.first_states.shape == (200, 3)


def test_an_agent_of_an_env_instance_saves_without_an_id_and_loads_with_env(tmp_path):
    agent = Agent(PointMass(), samples=80, features="poly:1").learn(160)
    agent.save(tmp_path / "p.json")
    data = json.loads((tmp_path / "p.json").read_text())
    assert data["env"] is None and "env=" in data["env_note"]
    back = Agent.load(tmp_path / "p.json")
    x = np.array([0.3, 0.1])
    assert np.array_equal(back.predict(x)[0], agent.predict(x)[0])  # predicts without an env
    with pytest.raises(ParameterError, match="env="):
        back.evaluate()
    back = Agent.load(tmp_path / "p.json", env=PointMass())
    assert back.evaluate(episodes=2).mean == agent.evaluate(episodes=2).mean


def test_a_loaded_file_never_runs_code(tmp_path):
    agent = Agent("CartPole-v1", samples=200, features="poly:1").learn(200)
    agent.save(tmp_path / "a.json")
    data = json.loads((tmp_path / "a.json").read_text())
    data["policy"]["model"]["features"]["type"] = "os.system"
    (tmp_path / "b.json").write_text(json.dumps(data))
    with pytest.raises(ParameterError, match="unknown type 'os.system'"):
        Agent.load(tmp_path / "b.json")
    (tmp_path / "c.json").write_text(json.dumps({"format": "wlps.policy/1"}))
    with pytest.raises(ParameterError, match="not a wlps agent file"):
        Agent.load(tmp_path / "c.json")


@dataclasses.dataclass(frozen=True)
class Cubes(FeatureMap):
    """A user's feature map: ``(1, x, x^3)``."""

    d_x: int = 1

    @property
    def n_features(self) -> int:
        return 1 + 2 * self.d_x

    def transform(self, X):
        X = np.asarray(X, dtype=float).reshape(-1, self.d_x)
        return np.hstack([np.ones((X.shape[0], 1)), X, X ** 3])


def test_a_registered_feature_map_saves_and_loads_by_name(tmp_path):
    from wlps.training import load_policy, save_policy

    model = wlps.SoftmaxPolicy(Cubes(d_x=4), 2)
    params = np.linspace(-1, 1, model.n_params)
    wlps.register_feature_map(Cubes)
    save_policy(tmp_path / "p.json", model, params)
    back = load_policy(tmp_path / "p.json")
    assert back.model == model and np.array_equal(back.params, params)
    with pytest.raises(ParameterTypeError, match="dataclass subclass of wlps.FeatureMap"):
        wlps.register_feature_map(int)
    Other = dataclasses.make_dataclass("Polynomial", [("d_x", int, 1)], bases=(FeatureMap,), frozen=True)
    with pytest.raises(ParameterError, match="taken"):
        wlps.register_feature_map(Other)
    with pytest.raises(ParameterTypeError, match="register_feature_map"):
        save_policy(tmp_path / "q.json", wlps.SoftmaxPolicy(Other(d_x=4), 2), np.zeros(2))


# ---------------------------------------------------------------------- acting
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_predict_one_and_a_batch_act_as_evaluate(env_id):
    agent = Agent(env_id, samples=200, features="poly:1", learner="paper").learn(400)
    rec = Recorder(gym.make(env_id))
    ev = agent.evaluate(env=rec, episodes=2, seed=5)
    assert ev.steps == len(rec.actions) > 0
    want = np.array(rec.actions)
    one = np.array([agent.predict(x)[0] for x in rec.obs])
    batch, state = agent.predict(np.array(rec.obs))
    assert state is None and batch.shape == one.shape == want.shape
    assert np.array_equal(one, want)  # one observation at a time, as evaluate acts: bit for bit
    # a batch is one matrix product, whose rounding may differ from row by row in the last bits
    np.testing.assert_allclose(batch, want, rtol=1e-12, atol=1e-12)
    if env_id == "Pendulum-v1":  # Box actions are clipped as evaluate does
        u, _ = agent.predict(np.array(rec.obs), deterministic=False)
        assert np.all(np.abs(u) <= 2.0)
    else:
        assert np.issubdtype(batch.dtype, np.integer)


# ---------------------------------------------------------------------- env forms
@pytest.mark.parametrize("exploration,samples", [("action", 100), (None, 1000)], ids=["action", "parameter"])
def test_an_instance_and_a_factory_of_it_train_alike(exploration, samples):
    """In action space, and in parameter space (Acrobot's default, on episodes of the time limit
    that gym.make's TimeLimit gives the Env): the id, the Env and its factory train alike."""
    kw = {"samples": samples, "n_envs": 2, "features": "poly:1", "seed": 4, "exploration": exploration}
    by_id = Agent("Acrobot-v1", **kw).learn(3 * samples)            # a SAME_STEP sync vector env too
    inst = Agent(gym.make("Acrobot-v1"), **kw).learn(3 * samples)    # itself + a deep copy
    fact = Agent(lambda: gym.make("Acrobot-v1"), **kw).learn(3 * samples)
    assert {a.config.exploration for a in (by_id, inst, fact)} == {exploration or "parameter"}
    _same_run(inst, fact)
    _same_run(by_id, fact)


def test_wrapped_custom_and_vector_envs_train():
    one = np.ones(1, dtype=np.float32)
    wrapped = Agent(gym.wrappers.RescaleAction(gym.make("Pendulum-v1"), -one, one), samples=100,
                    features="poly:1").learn(200)
    far = 1e6 * np.random.default_rng(1).standard_normal((20, 3))
    assert np.max(np.abs(wrapped.predict(far)[0])) == 1.0  # clipped to the wrapper's bounds
    limited = Agent(gym.wrappers.TimeLimit(PointMass(), 10), samples=100, features="poly:1").learn(200)
    custom = Agent(PointMass, samples=80, n_envs=2, features="poly:1-2").learn(240)
    vector = Agent(gym.make_vec("CartPole-v1", 2, vectorization_mode="sync"), samples=100,
                   features="poly:1").learn(200)
    for a in (wrapped, limited, custom, vector):
        assert np.all(np.isfinite(a.result_.params)) and a.env_steps_ >= 200
    assert limited.result_.first_states.shape == (100, 2)
    assert vector.config.n_envs == 2 and custom.config.n_envs == 2


MODULE = '''
import gymnasium as gym
import numpy as np
from gymnasium import spaces


class MyEnv(gym.Env):
    def __init__(self, dim=1):
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, self.observation_space.shape)
        return self.x.copy(), {}

    def step(self, u):
        self.x = self.x + 0.1 * float(np.clip(np.asarray(u).reshape(-1)[0], -1, 1))
        return self.x.copy(), -float(self.x @ self.x), False, False, {}


gym.register("MyEnv-v0", entry_point=MyEnv, max_episode_steps=20)
'''


def test_a_users_module_env_through_the_cli(tmp_path, monkeypatch, capsys):
    from wlps.cli import main

    (tmp_path / "tests_module.py").write_text(textwrap.dedent(MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    code = main(["run", "--env", "tests_module:MyEnv-v0", "--env-kwargs", "dim=2", "--iterations", "2",
                 "--samples", "100", "--features", "poly:1", "--episodes", "2", "--out", str(out)])
    text = capsys.readouterr()
    assert code == 0, text.err
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["env"] == "tests_module:MyEnv-v0" and run["config"]["env_kwargs"] == {"dim": 2}
    policy = json.loads((out / "policy.json").read_text())
    assert len(policy["model"]["features"]["mean"]) == 2  # trained on MyEnv(dim=2)
    # the env and its kwargs from the file (a dim=1 env would be refused by the spaces check)
    assert main(["eval", "--policy", str(out / "policy.json"), "--episodes", "2"]) == 0
    assert "tests_module:MyEnv-v0" in capsys.readouterr().out
    assert main(["run", "--env", "no_such_module:MyEnv-v0", "--out", str(tmp_path / "x")]) == 2
    assert "cannot import the module 'no_such_module'" in capsys.readouterr().err


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("make, error, words", [
    (lambda: Agent(42), ParameterTypeError, "env must be a Gymnasium id"),
    (lambda: Agent("CartPole-v1", lerner="paper"), ParameterTypeError, "Did you mean 'learner'"),
    (lambda: Agent("CartPole-v1", criterion="bic"), ParameterError, "criterion"),
    (lambda: Agent("CartPole-v1", samples=201, n_envs=2), ParameterError, "multiple of n_envs"),
    (lambda: Agent(PointMass(), env_kwargs={"target": 1.0}), ParameterError, "env_kwargs"),
    (lambda: Agent(lambda: 3, samples=80).learn(80), ParameterTypeError, "must return a gymnasium.Env"),
    (lambda: Agent("CartPole-v1").learn(0), ParameterError, "total_env_steps"),
    (lambda: Agent("CartPole-v1").learn(1.5), ParameterTypeError, "total_env_steps"),
    (lambda: Agent("CartPole-v1").learn(True), ParameterTypeError, "total_env_steps"),
    (lambda: Agent("CartPole-v1").predict(np.zeros(4)), NotTrainedError, "learn"),
    (lambda: Agent("NoSuchEnv-v0", samples=80).learn(80), ParameterError, "unknown Gymnasium id"),
    (lambda: Agent("CartPole-v1", exploration="params"), ParameterError, "exploration must be one of"),
    (lambda: Agent(gym.make_vec("CartPole-v1", 2), exploration="parameter"), ParameterError,
     "a vector env given as it is explores in action space"),
    (lambda: Agent(PointMass(), exploration="parameter"), ParameterError, "has none .* wrap it in "
                                                                           "gymnasium.wrappers.TimeLimit"),
])
def test_bad_input_raises_a_typed_one_line_error(make, error, words):
    with pytest.raises(error, match=words) as e:
        make()
    assert "\n" not in str(e.value)


def test_predict_refuses_a_wrong_shape():
    agent = Agent("CartPole-v1", samples=200, features="poly:1").learn(200)
    with pytest.raises(ShapeError, match=r"\(4,\) or \(n, 4\)"):
        agent.predict(np.zeros(3))


# ---------------------------------------------------------------------- episodes without an end
class Endless(PointMass):
    """PointMass whose episodes never end on their own (no truncation, never registered)."""

    def step(self, u):
        obs, r, _, _, info = super().step(u)
        return obs, r, False, False, info


def test_an_episode_no_env_ends_is_an_error_not_a_hang_and_max_steps_bounds_it(monkeypatch):
    """An evaluation episode that the env never ends (no time limit) would run forever: after
    the stated cap, a one-line error naming max_steps; with max_steps, the same episodes as under
    a TimeLimit of that length; an env that ends its own episodes needs neither."""
    import wlps.training.evaluation as ev

    monkeypatch.setattr(ev, "UNLIMITED_EPISODE_STEPS", 500)
    agent = Agent(Endless(), samples=80, seed=0).learn(160)  # training needs no episode end
    with pytest.raises(ParameterError, match="ran 500 steps and the env did not end it.*max_steps=N") as e:
        agent.evaluate(episodes=3)
    assert "\n" not in str(e.value)
    bounded = agent.evaluate(episodes=3, max_steps=40)
    limited = agent.evaluate(gym.wrappers.TimeLimit(Endless(), 40), episodes=3)
    np.testing.assert_array_equal(bounded.returns, limited.returns)
    assert bounded.steps == limited.steps == 3 * 40
    own = agent.evaluate(PointMass(), episodes=3)  # no TimeLimit, but it truncates at 40 itself
    assert own.steps == 3 * 40 and ev.time_limit(PointMass()) is None


ENDLESS_MODULE = """
import gymnasium as gym
from test_agent import Endless

gym.register("Endless-v0", entry_point=Endless)
"""


def test_wlps_run_on_an_id_whose_episodes_never_end_fails_in_one_line_and_writes_nothing(tmp_path, monkeypatch,
                                                                                         capsys):
    import wlps.training.evaluation as ev
    from wlps.cli import main

    monkeypatch.setattr(ev, "UNLIMITED_EPISODE_STEPS", 500)
    (tmp_path / "endless_module.py").write_text(ENDLESS_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    out = tmp_path / "run"
    argv = ["run", "--env", "endless_module:Endless-v0", "--iterations", "2", "--samples", "80", "--features",
            "poly:1", "--episodes", "2", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "did not end it" in err and "--env-kwargs max_episode_steps=N" in err and "\n" not in err
    assert not out.exists()
    assert main(argv + ["--env-kwargs", "max_episode_steps=40"]) == 0, capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["evaluation"]["steps"] == 2 * 40


# ---------------------------------------------------------------------- the CLI over the Agent
@pytest.mark.parametrize("extra", [["--criterion", "race", "--features", "poly:1,poly:2"],
                                   ["--criterion", "ic", "--learner", "paper", "--features", "poly:1-2"],
                                   ["--exploration", "parameter", "--criterion", "race", "--features", "poly:1,rbf:8",
                                    "--learner", "recommended", "--n-envs", "4", "--samples", "2000"]],
                         ids=["race", "ic", "parameter-race"])
def test_wlps_run_trains_the_agent_of_its_config_as_train_does(extra, tmp_path, monkeypatch, capsys):
    """A single `wlps run` of WLPS, in either exploration, is Agent.from_config(cfg).learn(budget)
    then evaluate: the policy, the records and the stop reason of wlps.training.train(cfg)."""
    from wlps import training as gr
    from wlps.cli import main

    calls = []
    real = Agent.learn
    monkeypatch.setattr(Agent, "learn", lambda self, *a, **k: calls.append(a) or real(self, *a, **k))
    argv = ["run", "--env", "CartPole-v1", "--iterations", "5", "--samples", "200", "--episodes", "3",
            "--out", str(tmp_path / "run")] + extra
    assert main(argv) == 0, capsys.readouterr().err
    assert calls == [(5 * (2000 if "parameter" in extra else 200),)]
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    policy = json.loads((tmp_path / "run" / "policy.json").read_text())
    res = gr.train(gr.GymRunConfig.from_dict(run["config"]))
    assert policy["params"] == res.params.tolist()
    record = json.loads(json.dumps(gr.run_record(res)))  # as run.json holds it

    def timeless(d):
        return {k: timeless(v) if isinstance(v, dict) else v for k, v in d.items() if "wall" not in k}

    assert timeless(run) == timeless(record)
    assert run["stop_reason"] == "max_iter"


def test_from_config_refuses_what_the_agent_does_not_train():
    from wlps import training as gr

    with pytest.raises(ParameterError, match="wlps.training.train"):
        Agent.from_config(gr.GymRunConfig.for_task("CartPole-v1", baseline="ars"))
    with pytest.raises(ParameterTypeError, match="GymRunConfig"):
        Agent.from_config({"env": "CartPole-v1"})
