"""Issue 22, every hostile input of its list: one line on stderr, the stated exit code (2 for
bad input, 1 for the environment), and a previous results folder untouched byte for byte.

Sizes are refused before any work (so within 2 s); policy files, sweep chunks, env ids whose
extra is missing and the smaller items each get their case. ``WLPS_FAILURE_TABLE=path`` records
each case (see tests/test_failures.py).
"""

import copy
import json
import shutil
import warnings

import gymnasium as gym
import numpy as np
import pytest

from test_cli import run
from test_failures import _run_case
from test_results_folder import SINGLE_FILES, TINY, single, sweep  # noqa: F401 (fixtures)


@pytest.fixture
def X(single, tmp_path):
    dst = tmp_path / "X"
    shutil.copytree(single, dst)
    return dst


# ------------------------------------------------------------------ sizes, refused before any work
SIZES = [
    ("features fourier:1000000000", TINY + ["--features", "fourier:1000000000"], "limit of 10,000 per candidate"),
    ("features poly:200 on 4 dimensions", TINY + ["--features", "poly:200"],
     "poly:200 has 70,058,751 features on 4 state dimensions"),
    ("features poly:1-1000000000", TINY + ["--features", "poly:1-1000000000"], "degrees"),
    ("features in all over the limit", TINY + ["--features", "fourier:9000/9001/9002/9003/9004/9005"],
     "in all, more than the limit of 50,000"),
    ("samples 1000000000", TINY + ["--samples", "1000000000"], "samples: a batch of 1,000,000,000 samples"),
    ("figure1 samples 1000000000", ["figure1", "--samples", "1000000000"], "samples: 1,000 trials"),
    ("eval episodes 10000000000", ["eval", "--env", "CartPole-v1", "--episodes", "10000000000"],
     "episodes: 10,000,000,000 evaluation episodes"),
    ("run episodes 10000000000 (checked before the training)", TINY + ["--episodes", "10000000000"],
     "episodes: 10,000,000,000 evaluation episodes"),
    ("seeds 0-1000000000", TINY + ["--seeds", "0-1000000000"], "more than the limit of 100,000 for a sweep"),
    ("iterations 10000000000", TINY + ["--iterations", "10000000000"], "iterations: a record of 10,000,000,000"),
    ("bench core trials 100000000", ["bench", "core", "--trials", "100000000"], "trials: 100,000,000 trials"),
    ("bench core baseline-trials 0", ["bench", "core", "--baseline-trials", "0"], "baseline_trials must be"),
]


@pytest.mark.parametrize("case, argv, needle", SIZES, ids=[c[0] for c in SIZES])
def test_a_size_is_refused_before_any_work(case, argv, needle, X, capsys):
    if argv[0] == "eval":
        argv = argv + ["--policy", str(X / "policy.json")]
    elif argv[0] != "bench":
        argv = argv + ["--overwrite", "--out", str(X)]
    _, seconds = _run_case(case, argv, X, capsys, 2, needle)
    assert seconds < 2


def test_a_memory_error_anywhere_is_one_line_exit_1(X, monkeypatch, capsys):
    import wlps.training as gr

    def oom(*a, **k):
        raise MemoryError

    monkeypatch.setattr(gr.TrainingRun, "advance", oom)  # in the middle of the training
    _run_case("MemoryError during training", TINY + ["--overwrite", "--out", str(X)], X, capsys, 1,
              "out of memory")


# ------------------------------------------------------------------ policy files
def _edit(path, data, change):
    d = copy.deepcopy(data)
    change(d)
    path.write_text(json.dumps(d))


def _rbf_policy(path):
    from wlps.training import policy_to_dict
    from wlps.features import RBF, Standardized
    from wlps.policies import SoftmaxPolicy

    X = np.random.default_rng(0).standard_normal((20, 4))
    model = SoftmaxPolicy(Standardized.fit(RBF.random(4, 3, 0, bandwidth=1.0), X), 2)
    return policy_to_dict(model, np.zeros(model.n_params))


def _nested(depth, open_, close):
    return open_ * depth + close * depth


POLICIES = [  # case, how the file is made from the good one's data, exit code, needle
    ("NaN params", lambda p, d: p.write_text(json.dumps(d).replace(
        str(d["params"][0]), "NaN", 1)), 2, "NaN is not a JSON number"),
    ("inf params", lambda p, d: p.write_text(json.dumps(d).replace(
        str(d["params"][0]), "1e999", 1)), 2, "params must be finite"),
    ("null params", lambda p, d: _edit(p, d, lambda e: e["params"].__setitem__(0, None)), 2,
     "flat list of numbers; got null"),
    ('"params": "abc"', lambda p, d: _edit(p, d, lambda e: e.__setitem__("params", "abc")), 2,
     "flat list of numbers; got str"),
    ("ragged params", lambda p, d: _edit(p, d, lambda e: e.__setitem__("params", [[1.0], [1.0, 2.0]])), 2,
     "flat list of numbers; got list"),
    ("too few params", lambda p, d: _edit(p, d, lambda e: e.__setitem__("params", e["params"][:-1])), 2,
     "params has 4 values but the model takes 5"),
    ("100 000 nested arrays", lambda p, d: p.write_text(_nested(100_000, "[", "]")), 2,
     "nested deeper than any wlps policy"),
    ("100 000 nested objects", lambda p, d: p.write_text(_nested(100_000, '{"a":', "}")), 2,
     "nested deeper than any wlps policy"),
    ("nested 40 deep in the model", lambda p, d: _edit(p, d, lambda e: e["model"].__setitem__(
        "n_actions", json.loads(_nested(40, "[", "]")))), 2, "nested more than 32 deep"),
    ("non-UTF-8 bytes", lambda p, d: p.write_bytes(b'{"format": "\xff\xfe"}'), 2, "is not UTF-8 text"),
    ('"model" a string', lambda p, d: _edit(p, d, lambda e: e.__setitem__("model", "SoftmaxPolicy")), 2,
     "model must be an object"),
    ('"model" a list', lambda p, d: _edit(p, d, lambda e: e.__setitem__("model", [1, 2])), 2,
     "model must be an object"),
    ("model a feature map, not a policy", lambda p, d: _edit(p, d, lambda e: e.__setitem__(
        "model", e["model"]["features"])), 2, "not a policy"),
    ("a short mean", lambda p, d: _edit(p, d, lambda e: e["model"]["features"].__setitem__(
        "mean", e["model"]["features"]["mean"][:3])), 2, "mean must have 4 entries; got 3"),
    ("ragged RBF centres", lambda p, d: _edit(p, _rbf_policy(p), lambda e: e["model"]["features"]["base"][
        "centres"][0].pop()), 2, "centres must be an (m, d_x) array of numbers; got ragged rows"),
    ("a 1 GiB policy.json", lambda p, d: open(p, "wb").truncate(2**30), 2, "more than the limit of 64 MiB"),
    ("params near 1e308 (the mean overflows)", lambda p, d: _edit(p, d, lambda e: e.__setitem__(
        "params", [1e308] * len(e["params"]))), 2, "overflow"),
]


@pytest.mark.parametrize("case, make, code, needle", POLICIES, ids=[c[0] for c in POLICIES])
def test_a_bad_policy_file_is_one_line(case, make, code, needle, X, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    make(bad, json.loads((X / "policy.json").read_text()))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # an overflow warning would reach stderr
        _run_case(f"policy.json: {case}", ["eval", "--env", "CartPole-v1", "--episodes", "2", "--policy",
                                           str(bad)], X, capsys, code, needle, names=[(bad, "bad.json")])


def test_the_good_policy_file_still_evaluates(X, capsys):
    """The cases above edit this file; unedited it evaluates as wlps run did."""
    code, out, err = run(["eval", "--env", "CartPole-v1", "--episodes", "2", "--policy", str(X / "policy.json")],
                         capsys)
    saved = json.loads((X / "policy.json").read_text())["evaluation"]["mean_return"]
    assert code == 0 and out.startswith(f"{saved:.2f} ± "), err


# ------------------------------------------------------------------ env ids whose extra is missing
def _missing(module):
    try:
        __import__(module)
    except ImportError:
        return True
    return False


EXTRAS = [("LunarLander-v3", "Box2D", "box2d"), ("tabular/Blackjack-v0", "jax", "jax"),
          ("Hopper-v2", "mujoco_py", "gymnasium-robotics"), ("GymV26Environment-v0", "shimmy", "shimmy")]


@pytest.mark.parametrize("command", ["run", "eval"])
@pytest.mark.parametrize("env, module, needle", EXTRAS, ids=[e[0] for e in EXTRAS])
def test_an_env_whose_extra_is_missing_is_one_line_naming_the_pip_install(command, env, module, needle, X,
                                                                         capsys):
    if not _missing(module):
        pytest.skip(f"{module} is installed here")
    argv = (TINY[:1] + ["--env", env] + TINY[3:] + ["--overwrite", "--out", str(X)] if command == "run" else
            ["eval", "--env", env, "--policy", str(X / "policy.json")])
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")  # a warning (Hopper-v2 "is out of date") would be a second line
        line, seconds = _run_case(f"{command} --env {env} without {module}", argv, X, capsys, 2, "pip install")
    assert needle in line and seconds < 2
    assert [str(w.message) for w in shown] == []  # the command line would print them


# ------------------------------------------------------------------ sweep chunks: redone and reported
def _set(name, value, index=0):
    def change(a):
        a = dict(a)
        v = a[name].copy()
        v.flat[index] = value
        a[name] = v
        return a
    return change


CHUNKS = [
    ("NaN parameters (SHA-256 updated)", _set("params", np.nan), "params is not"),
    ("model_index out of range", _set("model_index", 7), "model_index holds 7"),
    ("stop out of range", _set("stop", 99), "stop holds 99"),
    ("winners out of range", _set("winners", 5), "winners holds a model outside"),
    ("another seed", _set("seed", 9), "seed holds 9"),
]


@pytest.mark.parametrize("case, change, why", CHUNKS, ids=[c[0] for c in CHUNKS])
def test_a_tampered_sweep_chunk_is_redone_and_reported(case, change, why, sweep, tmp_path, capsys):
    from test_failures import _record
    from test_store import _tamper

    S = tmp_path / "S"
    shutil.copytree(sweep, S)
    expected = json.loads((S / "summary.json").read_text())
    _tamper(S / "chunks" / "chunk-00001.npz", change, fix_sha=True)
    argv = TINY + ["--seeds", "0-1", "--resume", "--out", str(S)]
    code, _, err = run(argv, capsys)
    _record(f"sweep chunk: {case}", argv, code, err, "redone; summary.json as before", [(S, "S")])
    assert (code, len(err.strip().splitlines())) == (0, 1), err
    assert err.strip().startswith("wlps run: resumed 1 chunk, redid 1: chunk 1: ") and why in err, err
    got = json.loads((S / "summary.json").read_text())
    for d in (got, expected):
        for r in d["rows"]:
            r.pop("wall_s")
    assert got["rows"] == expected["rows"]
    assert None not in json.loads((S / "seed-1" / "policy.json").read_text())["params"]


# ------------------------------------------------------------------ Discrete(n, start)
class _Shifted(gym.Env):
    """Discrete(3, start=-1): actions -1, 0, 1; the reward is the action, so a wrong offset shows."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
    action_space = gym.spaces.Discrete(3, start=-1)
    sent: list = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.ones(2), {}

    def step(self, a):
        assert self.action_space.contains(a), a
        _Shifted.sent.append(int(a))
        self.t += 1
        return np.ones(2), float(a), False, self.t >= 5, {}


def test_discrete_actions_are_offset_by_the_space_start():
    from wlps.training import evaluate
    from wlps.features import Identity
    from wlps.policies import SoftmaxPolicy
    from wlps.rollout import VectorEnvSampler, rollout

    gym.register("wlps-test/Shifted-v0", entry_point=_Shifted)
    model = SoftmaxPolicy(Identity(d_x=2), 3)
    p = np.zeros(model.n_params)
    p[model.n_params - 2:] = 20.0  # the last action's score: index 2 is the most probable
    policy = model.bind(p)
    _Shifted.sent.clear()
    ev = evaluate(policy, "wlps-test/Shifted-v0", 2, 0)
    assert _Shifted.sent == [1] * 10 and ev.mean == 5.0  # index 2 is the action start + 2 = 1
    _Shifted.sent.clear()
    batch, _ = rollout(_Shifted(), policy, 5, np.random.default_rng(0))
    assert _Shifted.sent == [int(u) - 1 for u in batch.U.ravel()]
    _Shifted.sent.clear()
    envs = gym.vector.SyncVectorEnv([_Shifted, _Shifted])
    sampler = VectorEnvSampler(envs, model, 10, np.random.default_rng(0))
    batch = sampler(policy)
    assert sorted(_Shifted.sent) == sorted(int(u) - 1 for u in batch.U.ravel())
    assert set(_Shifted.sent) <= {-1, 0, 1}


# ------------------------------------------------------------------ smaller items
SMALL = [
    ("POLY:1", TINY + ["--features", "POLY:1"], "write 'poly', not 'POLY'"),
    ("--n-jobs on a single run", TINY + ["--n-jobs", "2"], "add --seeds"),
    ("--backend on a single run", TINY + ["--backend", "loky"], "add --seeds"),
    ("--seed with --seeds", TINY + ["--seed", "3", "--seeds", "0-1"], "drop --seed 3"),
]


@pytest.mark.parametrize("case, argv, needle", SMALL, ids=[c[0] for c in SMALL])
def test_a_smaller_item_is_one_line(case, argv, needle, X, capsys):
    _, seconds = _run_case(case, argv + ["--overwrite", "--out", str(X)], X, capsys, 2, needle)
    assert seconds < 2
