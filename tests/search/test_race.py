"""The race of candidate searches (:mod:`wlps.search.race`): its error rate and its drop round on
candidates whose returns are known, exact step and batch accounting, reproducibility, the
one-candidate race as the plain run, and the ``--seeds`` round trip of a race.

References. Stub searches whose episode returns are i.i.d. N(mu_k, sigma^2): the chance that the
bounds drop a best candidate (at most ``delta``; about ``1 - Phi(sqrt(2) z)`` at one check of
two tied candidates), and the round in which a worse one goes (the first round whose bound width
``z (s_i + s_j)``, ``s = sigma / sqrt(n min(r, window))``, is below the gap), each with a
tolerance of a few binomial standard errors over a few hundred seeded races. Env steps counted at
``VectorEnv.step`` itself; seeded runs compared for exact equality.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from wlps import training as gr
from wlps.rollout import Batch
from wlps.search.driver import Request, drive
from wlps._validation import ParameterError
from wlps.search.race import Race, one_se_choice, race_z
from wlps.store import read_json, to_jsonable


# ------------------------------------------------------------------ candidates of known returns
class _Stub:
    """A search that learns nothing: it is told batches until ``max_iter`` (the shared one
    included), as a :class:`~wlps.search.selecting.SelectingWLPS` of the run's budget is."""

    def __init__(self, max_iter: int):
        self.max_iter, self.told, self.stop_reason = max_iter, 0, None

    @property
    def done(self) -> bool:
        return self.stop_reason is not None

    def ask(self):
        return self.told

    def tell(self, batch):
        if self.done:
            raise RuntimeError("told after it stopped")
        self.told += 1
        if self.told >= self.max_iter:
            self.stop_reason = "max_iter"

    def stop_diverged(self, why):
        self.stop_reason = "diverged"

    def result(self):
        return self.told


def _batch(returns, env_steps: int) -> Batch:
    """A batch that carries only what the race reads: its episode returns and env steps."""
    return Batch(X=np.zeros((2, 1)), U=np.zeros((2, 1)), rewards=np.zeros(2), terminated=np.zeros(2, bool),
                 truncated=np.ones(2, bool), next_state=np.zeros(1),
                 episode_returns=np.asarray(returns, dtype=float), env_steps=int(env_steps))


class _GaussianReturns:
    """The sampler of every stream: stream ``k`` ends ``n`` episodes per batch with returns
    N(mu_k, sigma^2) and takes 50-99 env steps, from ``default_rng([seed, k])``; it keeps what
    it drew, per stream, to check the race against."""

    def __init__(self, mu, sigma: float, n: int, seed: int):
        self.mu, self.sigma, self.n = np.asarray(mu, dtype=float), sigma, n
        self._rng = {k: np.random.default_rng([seed, k]) for k in range(self.mu.size)}
        self.drawn = {k: [] for k in range(self.mu.size)}   # per stream: (returns, env steps) per batch

    def __call__(self, request: Request) -> Batch:
        rng = self._rng[request.key]
        r = self.mu[request.key] + self.sigma * rng.standard_normal(self.n)
        s = int(rng.integers(50, 100))
        self.drawn[request.key].append((r, s))
        return _batch(r, s)

    @property
    def calls(self) -> int:
        return sum(len(v) for v in self.drawn.values())

    @property
    def env_steps(self) -> int:
        return sum(s for v in self.drawn.values() for _, s in v)


SHARED_STEPS = 7


def _race(mu, seed, *, max_batches, n=20, sigma=1.0, max_iter=None, z=None, **kw):
    """Race stubs of means ``mu``: the shared batch, then :func:`drive` until done."""
    race = Race([_Stub(max_iter or max_batches) for _ in mu], max_batches=max_batches, **kw)
    if z is not None:
        race.z = z
    sampler = _GaussianReturns(mu, sigma, n, seed)
    race.tell_shared(_batch(np.zeros(3), SHARED_STEPS))
    drive(race, sampler)
    return race, sampler


def _dropped_by_bounds(races, k) -> np.ndarray:
    return np.array([r.record().dropped_reason[k] == "bounds" for r in races])


def _se(p, n):
    """Binomial standard error of a fraction of ``n`` races with chance ``p``."""
    return math.sqrt(p * (1 - p) / n)


# ------------------------------------------------------------------ the error rate
def test_the_bounds_drop_a_best_candidate_at_most_at_the_stated_rate():
    """Three candidates tied at the best mean (the least favourable case of step 3: the best's
    rivals as good as it), five checks: over 300 races the bounds drop candidate 0 in at most
    ``delta`` of them (plus 3 binomial SE of ``delta``). The control with ``z = 0`` drops it at
    the first check unless its mean is the highest of three, so in at least 2/3 of 100 races
    (less 3 SE): the check has power."""
    kw = dict(max_batches=13, n=20, window=2, min_batches=2, deadline=1.0, delta=0.2)
    N = 300
    race = _race([0.0, 0.0, 0.0], 0, **kw)[0]
    assert race.z == race_z(0.2, 3, (13 - 1) // 2 - 2 + 1)  # 5 checks, 2 rivals
    dropped = _dropped_by_bounds([_race([0.0, 0.0, 0.0], s, **kw)[0] for s in range(N)], 0)
    assert dropped.mean() <= 0.2 + 3 * _se(0.2, N), dropped.mean()
    unbounded = _dropped_by_bounds([_race([0.0, 0.0, 0.0], s, z=0.0, **kw)[0] for s in range(100)], 0)
    assert unbounded.mean() >= 2 / 3 - 3 * _se(2 / 3, 100), unbounded.mean()


def test_one_check_of_two_tied_candidates_drops_at_the_gaussian_rate():
    """Two tied candidates, one check (``max_batches`` 5, ``min_batches`` 2, so ``C = 1`` and
    ``z = Phi^-1(1 - delta)``): the best goes when ``R_1 - R_0 > z (s_0 + s_1)``, whose chance
    with equal SEs is ``1 - Phi(sqrt(2) z / f)``, ``f = sqrt(1 + z^2 / (2 (N - 1)))`` for the
    noise of the estimated SEs of ``N`` episodes; the fraction of 500 races is that within 4
    binomial SE (two-sided, so a ``z`` twice or half the stated one fails), and below ``delta``."""
    delta, n, w, N = 0.25, 20, 2, 500
    kw = dict(max_batches=5, n=n, window=w, min_batches=2, deadline=1.0, delta=delta)
    races = [_race([0.0, 0.0], s, **kw)[0] for s in range(N)]
    z = races[0].z
    assert z == pytest.approx(norm.isf(delta), rel=1e-12)
    # the check happened once, after own round 2, with both still in: each window has n w episodes
    assert all(r.record().n[2].tolist() == [n * w, n * w] for r in races)
    p = norm.sf(math.sqrt(2) * z / math.sqrt(1 + z**2 / (2 * (n * w - 1))))
    frac = _dropped_by_bounds(races, 0).mean()
    assert abs(frac - p) <= 4 * _se(p, N), (frac, p)
    assert frac <= delta


def test_the_bonferroni_count_is_the_most_checks_a_race_makes():
    """``z`` is set from ``C`` = the most checks a race can make; a race of two candidates that
    nobody leaves early (tied means, a tiny ``delta``) makes exactly ``C`` checks (rounds with
    both in and ``min_batches`` own batches each), so ``delta / ((K - 1) sf(z))`` recovers it."""
    for max_batches, min_batches in ((21, 2), (22, 2), (9, 1), (9, 3)):
        race, _ = _race([0.0, 0.0], 0, max_batches=max_batches, min_batches=min_batches, window=2,
                        deadline=1.0, delta=1e-9)
        rec = race.record()
        both = np.isfinite(rec.mean).all(axis=1)
        checks = int(np.sum(both & (np.arange(rec.mean.shape[0]) >= min_batches)))
        assert sorted(rec.dropped_reason) == ["", "deadline"]  # decided when the next round would not fit
        assert checks == round(1e-9 / norm.sf(race.z)), (max_batches, min_batches, checks)


# ------------------------------------------------------------------ dropping a worse candidate
def test_a_clearly_worse_candidate_is_dropped_in_the_round_the_bound_predicts():
    """Means 0 and -1.4, sigma 1, 25 episodes per batch, window 4, ``delta`` 1e-6 over 12
    checks: the bounds drop candidate 1 once ``gap > z (s_0 + s_1) = 2 z sigma / sqrt(n min(r, w))``,
    i.e. in round ``r*`` = 3 (from the formula below), having spent ``n r*`` episodes.

    The tolerance: the observed gap after round ``r`` is N(gap, 2 s_r^2) (its bound width noisy
    through the estimated SEs: the variance factor ``1 + z^2 / (2 (N_r - 1))``), so the chance
    to leave before round ``r* - 1`` is at most the sum of the per-round chances, and the chance
    to stay past ``r* + 1`` at most that of not leaving in round ``r* + 1``; the fraction of 300
    races off by more than one round is at most their sum plus 3 binomial SE. A large ``z``
    (small ``delta``) makes the round sharp."""
    sigma, gap, n, w, delta, B, N = 1.0, 1.4, 25, 4, 1e-6, 25, 300
    z = race_z(delta, 2, (B - 1) // 2 - 1 + 1)
    s = lambda r: sigma / math.sqrt(n * min(r, w))  # noqa: E731
    r_star = next(r for r in range(1, B) if gap > 2 * z * s(r))
    assert r_star == 3

    def leaves(r):  # the chance that the bounds drop it in round r
        return norm.cdf((gap - 2 * z * s(r)) / (math.sqrt(2) * s(r) * math.sqrt(1 + z**2 / (2 * (n * min(r, w) - 1)))))

    p_off = sum(leaves(r) for r in range(1, r_star - 1)) + (1 - leaves(r_star + 1))
    assert p_off < 0.05  # "almost all": at least 95 % of the races within one round
    # the stubs stop after 8 batches (the shared one and 7 own): a race still undecided then is off
    races = [_race([0.0, -gap], seed, max_batches=B, n=n, sigma=sigma, window=w, min_batches=1, deadline=1.0,
                   delta=delta, max_iter=8)[0] for seed in range(N)]
    assert races[0].z == pytest.approx(z, rel=1e-12)
    recs = [r.record() for r in races]
    rounds = np.array([rec.dropped_round[1] if rec.dropped_reason[1] == "bounds" else B for rec in recs])
    off = np.abs(rounds - r_star) > 1
    assert off.mean() <= p_off + 3 * _se(p_off, N), (np.bincount(np.minimum(rounds, 9)), p_off)
    assert not any(rec.dropped_reason[0] for rec in recs)  # the best is never dropped
    on_time = [rec for rec, o in zip(recs, off) if not o]
    # when it left, its window held n min(r, w) episodes of its own and the race had taken the
    # shared batch's steps and every candidate's own steps until then
    for rec in on_time:
        r = rec.dropped_round[1]
        assert rec.n[r, 1] == n * min(r, w)
        assert rec.dropped_steps[1] == SHARED_STEPS + rec.steps[r].sum() == rec.decided_steps


# ------------------------------------------------------------------ the deadline's rule
def test_one_se_choice_against_a_brute_force_over_random_scores():
    """On 2000 random score tables (NaNs, ties of size and of mean included), the one-SE choice is
    what a direct reading of its definition gives: the smallest size among the candidates whose
    mean is at least the best mean minus the best's SE, the first of them on a tie."""
    rng = np.random.default_rng(7)
    for _ in range(2000):
        K = int(rng.integers(1, 6))
        m = np.round(rng.normal(0, 1, K), 1)
        m[rng.random(K) < 0.2] = np.nan
        s = rng.choice([0.0, 0.1, 0.5, 2.0, np.inf], K)
        z = rng.integers(1, 4, K)
        got = one_se_choice(m, s, z)
        finite = [k for k in range(K) if m[k] == m[k]]
        if not finite:
            want = min(range(K), key=lambda k: (z[k], k))
        else:
            b = max(finite, key=lambda k: (m[k], -k))
            within = [k for k in finite if m[k] >= m[b] - s[b]]
            want = min(within, key=lambda k: (z[k], k))
        assert got == want, (m, s, z, got, want)


def _deadline_races(rule, N, sizes=(5, 1, 0)):
    """``N`` races of candidates N(0, 1), N(0, 1), N(-1, 1) of ``sizes`` parameters, 20 episodes
    per batch, no bound drop possible (``delta`` 1e-12) before the deadline after two own
    batches each (the window): the deadline's rule alone chooses."""
    return [_race([0.0, 0.0, -1.0], s, max_batches=20, n=20, window=2, min_batches=2, deadline=7 / 20,
                  delta=1e-12, deadline_rule=rule, sizes=sizes)[0] for s in range(N)]


def test_the_one_se_deadline_keeps_the_smaller_of_two_tied_candidates_at_its_rate():
    """Candidates 0 (5 parameters) and 1 (1 parameter) are tied, candidate 2 (0 parameters) is
    1 worse, 6 of its SEs (within the bounds' width at this ``z``, so only the deadline drops it). At the deadline each window holds 40 episodes, so ``s = 1/sqrt(40)`` and
    ``R_0 - R_1 ~ N(0, 2 s^2)``: the one-SE rule keeps 1 unless 0 leads by more than ``s_0``,
    i.e. with chance ``Phi(1/sqrt(2))`` = 0.760 (the SE's own noise aside), and never keeps 2; the
    leader rule keeps 1 half the time. Over 400 races each, within 4 binomial SE; the kept
    candidate is, in every race, the brute-force reading of the rule on the recorded round."""
    N, p = 400, norm.cdf(1 / math.sqrt(2))
    one_se = _deadline_races("one-se", N)
    leader = _deadline_races("leader", N)
    for r in one_se:
        rec = r.record()
        d = int(np.flatnonzero(np.array(rec.dropped_reason) == "deadline")[0])
        t = rec.dropped_round[d]
        m, s = rec.mean[t], rec.se[t]
        b = int(np.nanargmax(m))
        within = [k for k in range(3) if m[k] >= m[b] - s[b]]
        assert rec.winner == min(within, key=lambda k: ((5, 1, 0)[k], k))
        assert rec.dropped_reason.count("deadline") == 2
        d = rec.to_dict()  # run.json says which rule chose, and whom the leader rule would have kept
        assert d["deadline_rule"] == "one-se" and d["deadline_leader"] == rec.names[b]
    kept1 = np.mean([r.winner == 1 for r in one_se])
    assert abs(kept1 - p) <= 4 * _se(p, N), kept1
    assert not any(r.winner == 2 for r in one_se + leader)
    assert all(r.record().to_dict()["deadline_leader"] == r.names[r.winner] for r in leader)
    assert all(r.record().deadline_rule == "leader" for r in leader)
    lead1 = np.mean([r.winner == 1 for r in leader])
    assert abs(lead1 - 0.5) <= 4 * _se(0.5, N), lead1


def test_the_one_se_deadline_with_default_sizes_prefers_the_first_candidate():
    """Without ``sizes`` the declared order is the simplicity: the first of two tied candidates
    is kept at the same rate as the smaller one above."""
    N, p = 300, norm.cdf(1 / math.sqrt(2))
    races = [_race([0.0, 0.0], s, max_batches=20, n=20, window=2, min_batches=2, deadline=5 / 20, delta=1e-12,
                   deadline_rule="one-se")[0] for s in range(N)]
    kept0 = np.mean([r.winner == 0 for r in races])
    assert abs(kept0 - p) <= 4 * _se(p, N), kept0


def test_a_bad_deadline_rule_or_sizes_is_a_one_line_error():
    with pytest.raises(ParameterError, match="deadline_rule"):
        Race([_Stub(3)], max_batches=3, deadline_rule="simplest")
    with pytest.raises(ParameterError, match="sizes must give the 2"):
        Race([_Stub(3), _Stub(3)], max_batches=3, sizes=[1])
    with pytest.raises(ParameterError, match="race_rule"):
        gr.GymRunConfig.for_task("CartPole-v1", criterion="race", options={"race_rule": "simplest"})


def test_a_race_run_gives_the_one_se_rule_its_candidates_parameter_counts(monkeypatch):
    """``--option race_rule=one-se``: the trainer hands the race each candidate model's
    ``n_params`` (poly:1 < rbf:8 on CartPole's 4-dim state) and the rule."""
    seen = {}
    real = Race.__init__

    def spy(self, searches, **kw):
        seen.update(kw)
        real(self, searches, **kw)

    monkeypatch.setattr(Race, "__init__", spy)
    cfg = gr.GymRunConfig.for_task("CartPole-v1", criterion="race", features="poly:1,rbf:8", iterations=4,
                                   samples=200, n_envs=1, eval_episodes=1, options={"race_rule": "one-se"})
    res = gr.train(cfg)
    assert seen["deadline_rule"] == "one-se"
    assert seen["sizes"] == [m.n_params for m in gr.candidate_models(cfg, np.random.default_rng(0).normal(size=(50, 4)), "softmax",
                                                                         gr.check_task(cfg)[2])[1]]
    assert seen["sizes"][0] < seen["sizes"][1]
    assert res.race is not None


# ------------------------------------------------------------------ the scores and the budget
def test_the_score_is_each_candidates_own_last_window_of_returns():
    """Row ``r`` of the record holds, per surviving candidate, the mean and SE (sd with ddof 1
    over sqrt of the count) of the returns its own last ``window`` batches drew, the steps it has
    taken, and its batch's mean return, computed here from the sampler's draws; the shared batch
    is nobody's window."""
    for window in (1, 2, 3):
        race, sampler = _race([0.0, -0.3, 0.2], 4, max_batches=30, n=5, window=window, min_batches=2,
                              deadline=0.6, delta=0.05)
        rec = race.record()
        assert rec.n[0].tolist() == [0, 0, 0] and np.isnan(rec.mean[0]).all()
        for k in range(3):
            drawn = sampler.drawn[k]
            for r in range(1, rec.mean.shape[0]):
                own = min(r, len(drawn))
                if rec.dropped_round[k] >= 0 and r > rec.dropped_round[k]:
                    assert np.isnan(rec.mean[r, k]) and rec.n[r, k] == 0
                    continue
                last = np.concatenate([ret for ret, _ in drawn[max(own - window, 0):own]])
                assert rec.n[r, k] == last.size == 5 * min(r, window)
                np.testing.assert_allclose(rec.mean[r, k], last.mean(), rtol=1e-13)
                if last.size > 1:
                    np.testing.assert_allclose(rec.se[r, k], last.std(ddof=1) / math.sqrt(last.size), rtol=1e-12)
                np.testing.assert_allclose(rec.batch_return[r, k], drawn[r - 1][0].mean(), rtol=1e-13)
                assert rec.steps[r, k] == sum(st for _, st in drawn[:own])


@pytest.mark.parametrize("K,max_batches,deadline", [(2, 6, 0.35), (3, 10, 1.0), (3, 4, 1.0), (4, 3, 0.35),
                                                    (5, 2, 1.0), (1, 7, 0.35)])
def test_the_budget_in_batches_and_env_steps_is_exact(K, max_batches, deadline):
    """The race samples ``max_batches`` batches in all, the shared one counted once, also when
    a full round of every candidate does not fit after the shared batch (then the first
    candidate is kept: no own return is known yet); ``env_steps`` is the shared batch's steps
    plus every step any candidate's sampler took, and the record's per-candidate steps sum to it."""
    race, sampler = _race([0.0] * K, 1, max_batches=max_batches, window=2, min_batches=2, deadline=deadline)
    assert race.done and race.stop_reason == "max_iter"
    assert race.batches == 1 + sampler.calls == max_batches
    assert race.env_steps == SHARED_STEPS + sampler.env_steps
    rec = race.record()
    assert SHARED_STEPS + rec.steps[-1].sum() == race.env_steps
    assert sum(race.alive) == 1 and (rec.decided_steps >= 0)


def test_windows_in_which_no_episode_ended_compare_nothing():
    """Episodes longer than a window (Pendulum-v1's 200 steps at 50 per sub-env and batch): a
    check at which no survivor's window holds an episode drops nobody by the bounds (it used to
    raise ValueError from ``max`` of no lower bound), and the race still ends at its budget."""
    race, sampler = _race([0.0, -5.0], 0, max_batches=8, n=0, window=1, min_batches=1, deadline=1.0)
    rec = race.record()
    assert rec.n.sum() == 0 and "bounds" not in rec.dropped_reason
    assert race.batches == 1 + sampler.calls == 8 and race.stop_reason == "max_iter"


def test_a_candidate_whose_sampling_diverges_leaves_and_the_budget_holds():
    """:func:`drive` tells a diverged sample as None: that candidate stops ("diverged") and
    leaves with reason "stopped" after that round, its batch is counted in the budget (no steps
    are reported for it), and the others go on to ``max_batches``."""
    class Diverging(_GaussianReturns):
        def __call__(self, request):
            if request.key == 1 and len(self.drawn[1]) == 1:
                self.drawn[1].append((np.empty(0), 0))
                return None
            return super().__call__(request)

    race = Race([_Stub(12) for _ in range(3)], max_batches=12, window=2, min_batches=3, deadline=1.0)
    sampler = Diverging([0.0, 0.0, 0.0], 1.0, 20, 0)
    race.tell_shared(_batch(np.zeros(3), SHARED_STEPS))
    drive(race, sampler)
    rec = race.record()
    assert race.searches[1].stop_reason == "diverged"
    assert rec.dropped_reason[1] == "stopped" and rec.dropped_round[1] == 2
    assert race.batches == 1 + sampler.calls == 12 and race.stop_reason == "max_iter"
    assert race.env_steps == SHARED_STEPS + sampler.env_steps


# ------------------------------------------------------------------ through train
RACE = dict(criterion="race", features="poly:1,rbf:8", iterations=6, eval_episodes=2)
CARTPOLE = dict(samples=300, n_envs=2)


@pytest.fixture(scope="module")
def cartpole_runs():
    """``train`` of the CartPole race at seeds 0 and 1 (shared by the tests below)."""
    return {s: gr.train(gr.GymRunConfig.for_task("CartPole-v1", seed=s, **RACE, **CARTPOLE)) for s in (0, 1)}


def _count_env_steps(monkeypatch):
    """Count every sub-environment step at ``VectorEnv.step`` of every env ``train`` makes, and
    every sampler call (one per batch)."""
    import wlps.rollout as rollout

    count = {"steps": 0, "batches": 0}
    make = rollout.make_vector_env

    def counting_make(env_id, n_envs, **kw):
        envs = make(env_id, n_envs, **kw)
        step = envs.step

        def counted(actions):
            count["steps"] += envs.num_envs
            return step(actions)

        envs.step = counted
        return envs

    call = rollout.VectorEnvSampler.__call__

    def counting_call(self, params):
        count["batches"] += 1
        return call(self, params)

    monkeypatch.setattr(rollout, "make_vector_env", counting_make)
    monkeypatch.setattr(rollout.VectorEnvSampler, "__call__", counting_call)
    return count


@pytest.mark.parametrize("env,given", [
    ("CartPole-v1", dict(**RACE, **CARTPOLE)),
    ("Pendulum-v1", dict(**RACE, samples=400, n_envs=2)),
    # three candidates and three batches: the shared one, then one for the first candidate only
    ("CartPole-v1", dict(RACE, features="poly:1,rbf:8,fourier:8", iterations=3, **CARTPOLE)),
])
def test_train_counts_every_env_step_of_every_candidate(monkeypatch, env, given):
    """``res.samples`` is the number of ``VectorEnv.step`` sub-environment steps of training
    (every candidate's stream, autoreset steps included), the per-round steps end there and
    never decrease, and the race samples ``iterations`` batches in all."""
    count = _count_env_steps(monkeypatch)
    res = gr.train(gr.GymRunConfig.for_task(env, **given))
    assert res.samples == count["steps"] > 0
    assert count["batches"] == given["iterations"]
    assert res.env_steps[-1] == res.samples and np.all(np.diff(res.env_steps) > 0)
    rec = res.race
    assert res.env_steps[0] + rec.steps[-1].sum() == res.samples
    assert res.env_steps.size == rec.leader.size  # one row per round


def test_two_seeded_race_runs_are_identical(cartpole_runs):
    """run.json data of two runs of one seed are equal (wall time aside); another seed's are not."""
    def record(res):
        return {k: v for k, v in to_jsonable(gr.run_record(res)).items() if k != "wall_s"}

    again = gr.train(gr.GymRunConfig.for_task("CartPole-v1", seed=0, **RACE, **CARTPOLE))
    assert record(again) == record(cartpole_runs[0])
    np.testing.assert_array_equal(again.params, cartpole_runs[0].params)
    assert record(cartpole_runs[1])["iterations"] != record(cartpole_runs[0])["iterations"]


# ------------------------------------------------------------------ a race of one is the plain run
def _plain_run(cfg):
    """Algorithm 2 driven by hand, as train builds it: the zero policy's batch, the candidates
    fitted on its states, one SelectingWLPS over all of them, then ask -> sampler -> tell."""
    from wlps.rollout import VectorEnvSampler, make_vector_env
    from wlps.search.selecting import SelectingWLPS

    kind, obs, act = gr.check_task(cfg)
    zero = gr.learners._zero_model(cfg, kind, obs, act)
    sampler = VectorEnvSampler(make_vector_env(cfg.env, cfg.n_envs), zero, cfg.samples,
                               np.random.default_rng(cfg.seed))
    batch = sampler(zero.bind(zero.initial_params()))
    names, models = gr.candidate_models(cfg, batch.X, kind, act)
    search = SelectingWLPS(models, models[0].initial_params(), weighting=gr.learners._weighting(cfg), beta=cfg.beta,
                           criterion=cfg.criterion, learner=gr.learners._learner(cfg, batch.X.copy()),
                           select_every=gr.options._option(cfg, "select_every"), names=names, max_iter=cfg.iterations)
    returns, steps = [], []
    try:
        while True:
            search.tell(batch)
            r = batch.episode_returns
            returns.append(r.mean() if r.size else np.nan)
            steps.append(sampler.env_steps)
            if search.done:
                break
            batch = sampler(search.ask())
    finally:
        sampler.envs.close()
    return search.result(), np.array(returns), np.array(steps)


@pytest.mark.parametrize("env,given", [
    ("CartPole-v1", dict(criterion="ic", features="poly:1,rbf:8", iterations=6, samples=300, n_envs=2,
                         options={"report": "last"})),
    ("Pendulum-v1", dict(criterion="ic", features="poly:1-2", iterations=4, samples=400, n_envs=2,
                         options={"report": "last"})),
])
def test_a_one_candidate_race_is_the_plain_run(env, given):
    """The IC run (a race of one SelectingWLPS over every model) is, bit for bit, that search
    driven by hand on its sampler: the same parameters, model, per-iteration returns, steps and
    selections."""
    cfg = gr.GymRunConfig.for_task(env, eval_episodes=1, **given)
    res = gr.train(cfg)
    plain, returns, steps = _plain_run(cfg)
    np.testing.assert_array_equal(res.params, plain.params)
    assert res.model_index == plain.model_index and res.stop_reason == plain.stop_reason
    np.testing.assert_array_equal(res.returns, returns)
    np.testing.assert_array_equal(res.env_steps, steps)
    np.testing.assert_array_equal(res.winners, plain.winners)


def test_a_race_of_one_family_is_the_ic_run_of_it():
    """``criterion="race"`` with one family is ``criterion="ic"`` with it: parameters, returns,
    steps and evaluation bit for bit (the race adds only its record)."""
    kw = dict(features="poly:1", iterations=5, samples=300, n_envs=2, seed=3, eval_episodes=2)
    race = gr.train(gr.GymRunConfig.for_task("CartPole-v1", criterion="race", **kw))
    ic = gr.train(gr.GymRunConfig.for_task("CartPole-v1", criterion="ic", **kw))
    for name in ("params", "returns", "env_steps", "winners"):
        np.testing.assert_array_equal(getattr(race, name), getattr(ic, name), err_msg=name)
    np.testing.assert_array_equal(race.evaluation.returns, ic.evaluation.returns)
    assert race.race.winner == 0 and race.race.z == 0.0 and ic.race is None


# ------------------------------------------------------------------ seeds
def test_a_race_sweep_gives_the_single_runs_and_an_iqm_and_interval(tmp_path, cartpole_runs):
    """A ``--seeds 0,1`` race sweep (sequential backend) writes per-seed run.json equal to the
    single runs (wall time aside) and a summary whose IQM is the mean of the middle 50 % of the
    sorted seed means and whose bootstrap interval brackets their mean."""
    cfg = gr.GymRunConfig.for_task("CartPole-v1", **RACE, **CARTPOLE)
    data, _ = gr.run_sweep(gr.SweepConfig(cfg, (0, 1)), tmp_path / "sweep", backend="sequential")
    for s in (0, 1):
        saved = read_json(tmp_path / "sweep" / f"seed-{s}" / "run.json")
        single = to_jsonable(gr.run_record(cartpole_runs[s]))
        assert {k: v for k, v in saved.items() if k != "wall_s"} == {k: v for k, v in single.items()
                                                                    if k != "wall_s"}
        assert saved["race"]["candidates"] == ["poly:1", "rbf:8"]
    means = np.sort([cartpole_runs[s].evaluation.mean for s in (0, 1)])
    a = data["across_seeds"]
    assert a["iqm"] == pytest.approx(_iqm(means), rel=1e-12)
    lo, hi = a["bootstrap_ci"]
    assert lo <= means.mean() <= hi and means[0] <= lo and hi <= means[-1]
    assert sum(data["race"]["winners"].values()) == 2


def _iqm(x):
    """The mean of the middle 50 % of the sorted values (a quarter cut from each end, rounded down)."""
    x = np.sort(np.asarray(x, dtype=float))
    cut = x.size // 4
    return x[cut:x.size - cut].mean()


def test_seed_statistics_iqm_and_interval_against_a_direct_computation():
    """Eight seed means: the IQM is the mean of the 4 middle ones; the 95 % percentile bootstrap
    interval of the mean brackets the mean, within the range, and narrower than it."""
    x = np.array([-900.0, -200.0, -180.0, -175.0, -160.0, -150.0, -140.0, 40.0])
    st = gr.seed_statistics(np.random.default_rng(0).permutation(x))
    assert st["iqm"] == pytest.approx(x[2:6].mean(), rel=1e-12) == pytest.approx(_iqm(x))
    lo, hi = st["ci"]
    assert x.min() < lo < x.mean() < hi < x.max()


# ------------------------------------------------------------------ a race in parameter space
PARAM = dict(exploration="parameter", learner="recommended", n_envs=4, eval_episodes=2,
             options={"kl": 0.4, "param_variance": 0.04})


@pytest.mark.parametrize("env,samples", [("CartPole-v1", 2000), ("Pendulum-v1", 800)])
def test_a_one_candidate_parameter_race_is_the_one_model_run(env, samples):
    """``exploration="parameter"``, ``criterion="race"`` over one family is the one-model run
    (``criterion="ic"``) bit for bit: parameters, per-iteration returns and steps, evaluation."""
    kw = dict(PARAM, features="poly:1", iterations=5, samples=samples, seed=2)
    race = gr.train(gr.GymRunConfig.for_task(env, criterion="race", **kw))
    one = gr.train(gr.GymRunConfig.for_task(env, criterion="ic", **kw))
    for name in ("params", "returns", "env_steps"):
        np.testing.assert_array_equal(getattr(race, name), getattr(one, name), err_msg=name)
    np.testing.assert_array_equal(race.evaluation.returns, one.evaluation.returns)
    assert race.race.winner == 0 and race.race.z == 0.0 and one.race is None
    assert race.stop_reason == one.stop_reason == "max_iter"


def test_a_parameter_race_counts_every_env_step_and_spends_its_batches(monkeypatch):
    """Three candidates of CartPole's controllers: ``samples`` is every ``VectorEnv.step``
    sub-environment step of every stream (the shared zero-policy batch once), ``iterations``
    batches are sampled in all, the record's per-candidate steps sum to it, and the reported
    controller is the winner's search mean on the winner's model."""
    count = _count_env_steps(monkeypatch)
    cfg = gr.GymRunConfig.for_task("CartPole-v1", criterion="race", features="poly:1,rbf:8,fourier:8",
                                   iterations=8, samples=2000, seed=1, **PARAM)
    res = gr.train(cfg)
    assert res.samples == count["steps"] > 0
    assert count["batches"] == 8
    rec = res.race
    assert res.env_steps[0] + rec.steps[-1].sum() == res.samples
    assert res.env_steps.size == rec.leader.size and np.all(np.diff(res.env_steps) > 0)
    assert rec.names == ("poly:1", "rbf:8", "fourier:8") and res.model_index == rec.winner
    assert res.params.shape == (res.model.n_params,) and res.model.n_params == res.n_params[rec.winner]
    assert sorted(rec.dropped_reason).count("") == 1


def test_a_parameter_race_is_reproducible_and_seeded():
    kw = dict(PARAM, criterion="race", features="poly:1,rbf:8", iterations=6, samples=2000)
    a, b = (gr.train(gr.GymRunConfig.for_task("CartPole-v1", seed=4, **kw)) for _ in range(2))
    c = gr.train(gr.GymRunConfig.for_task("CartPole-v1", seed=5, **kw))
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert not np.array_equal(a.returns, c.returns)


def test_a_parameter_run_over_several_candidates_needs_the_race():
    with pytest.raises(ParameterError, match="add --criterion race"):
        gr.GymRunConfig.for_task("CartPole-v1", exploration="parameter", criterion="ic",
                                 features="poly:1,rbf:8", n_envs=4, samples=2000)
    # --exploration parameter alone on a raced task's entry: the race keeps the whole set only when asked
    assert gr.GymRunConfig.for_task("Pendulum-v1", exploration="parameter", samples=800).features == "poly:1"
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", exploration="parameter", criterion="race", samples=800)
    assert cfg.features == gr.GymRunConfig.for_task("Pendulum-v1").features
