"""The one driver loop (wlps.search.driver): every search offers its protocol, and drive() runs it.

Runs on the paper's LQG (``LQGSampler``), where a few iterations take milliseconds.
"""

import numpy as np
import pytest

from wlps import LinearGaussianPolicy, Polynomial
from wlps.envs import LQGTask
from wlps.rollout import LQGSampler
from wlps.search.baselines.registry import METHODS, Settings
from wlps.search.driver import Request, Search, drive
from wlps.search.parameter import ParameterWLPS
from wlps.search.race import Race
from wlps.search.selecting import SelectingWLPS
from wlps.search.wlps import WLPS

MODEL = LinearGaussianPolicy(Polynomial(1), variance=0.5)


def _searches():
    start = np.array([0.0, -0.5])
    out = {"WLPS": WLPS(MODEL, start, reward_offset=10.0, max_iter=3),
           "SelectingWLPS": SelectingWLPS([MODEL], start, reward_offset=10.0, max_iter=3),
           "ParameterWLPS": ParameterWLPS(LinearGaussianPolicy(Polynomial(1), variance=0.5), start, episodes=2,
                                          rng=np.random.default_rng(0), max_iter=3),
           "Race": Race([WLPS(MODEL, start, reward_offset=10.0, max_iter=3)], max_batches=3)}
    for name, m in METHODS.items():
        if m.requires is None:
            hyper = m.tuned(2, 20)
            out[name] = m.per_trial(MODEL, start, np.random.default_rng(1), Settings(0.99, 20, 3, hyper))
    return out


@pytest.mark.parametrize("name", sorted(_searches()))
def test_every_search_offers_the_protocol(name):
    assert isinstance(_searches()[name], Search)


def test_drive_is_the_ask_sample_tell_loop():
    """drive(WLPS) gives the parameters of the loop written out, bit for bit."""
    task = LQGTask(reward_offset=10.0)

    def run(by_hand):
        search = WLPS(MODEL, np.array([0.0, -0.5]), reward_offset=10.0, max_iter=5)
        sampler = LQGSampler(task, MODEL, 200, np.random.default_rng(3))
        if by_hand:
            while not search.done:
                search.tell(sampler(search.ask()))
            return search.result()
        return drive(search, sampler)

    a, b = run(True), run(False)
    np.testing.assert_array_equal(a.params, b.params)
    assert a.n_iter == b.n_iter == 5


def test_a_diverged_sample_stops_a_single_search_and_only_its_candidate_in_a_race():
    """None from the sampler: a single search stops "diverged"; in a race only the candidate
    whose sample diverged leaves, the others go on."""
    task = LQGTask(reward_offset=10.0)
    search = WLPS(MODEL, np.array([0.0, -0.5]), reward_offset=10.0, max_iter=5)
    res = drive(search, lambda p: None)
    assert res.stop_reason == "diverged" and res.n_iter == 0

    samplers = [LQGSampler(task, MODEL, 200, np.random.default_rng(k)) for k in range(2)]
    cands = [WLPS(MODEL, np.array([0.0, -0.5]), reward_offset=10.0, max_iter=9) for _ in range(2)]
    race = Race(cands, max_batches=9, min_batches=1)
    race.tell_shared(samplers[0](cands[0].ask()))

    def sample(request: Request):
        return None if request.key == 1 else samplers[request.key](request.policy)

    drive(race, sample)
    assert cands[1].stop_reason == "diverged" and race.record().dropped_reason[1] == "stopped"
    assert race.winner == 0 and race.stop_reason == "max_iter" and race.batches == 9
