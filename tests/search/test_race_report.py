"""The race's report of the best iterate (``report="best"``): the policy whose batch returned most.

The learner that does not undo its progress (issue 20, item 2): a run whose last iterate fell
back reports the iterate of its best batch, the shared first batch (the start policy) included.
"""

import numpy as np

from wlps.rollout import Batch
from wlps.search.race import Race


class _Walk:
    """A stub search: its policy is the number of tells so far; it never stops by itself."""

    def __init__(self, max_iter=100):
        self.t, self.max_iter, self.stop_reason = 0, max_iter, None

    @property
    def done(self):
        return self.stop_reason is not None

    def ask(self):
        return ("policy", self.t)

    def tell(self, batch):
        self.t += 1
        if self.t >= self.max_iter:
            self.stop_reason = "max_iter"

    def stop_diverged(self, why):
        self.stop_reason = "diverged"

    def result(self):
        return self.t


def _batch(returns, steps=10):
    n = steps
    return Batch(X=np.zeros((n, 1)), U=np.zeros((n, 1)), rewards=np.zeros(n), terminated=np.zeros(n, bool),
                 truncated=np.zeros(n, bool), next_state=np.zeros(1),
                 episode_returns=np.asarray(returns, dtype=float), env_steps=steps)


def test_the_best_iterate_is_the_policy_of_the_batch_that_returned_most():
    """Returns rise to a peak at the batch of the third policy, then fall (a learner that
    undid its progress): the report is that policy, not the last."""
    means = [1.0, 2.0, 9.0, 4.0, 3.0, 0.5]
    race = Race([_Walk()], max_batches=len(means))
    race.tell_shared(_batch([means[0], means[0]]))
    for m in means[1:]:
        (req,) = race.ask()
        race.tell([_batch([m - 0.1, m + 0.1])])
    assert race.done and race.stop_reason == "max_iter"
    ret, policy = race.best_iterate()
    assert policy == ("policy", 2) and ret == 9.0
    assert race.result() == len(means)  # the learner's own report is the last iterate


def test_the_start_policy_is_reported_when_no_later_iterate_returns_more():
    """A run that only got worse reports the policy of the shared first batch (the start)."""
    race = Race([_Walk()], max_batches=4)
    race.tell_shared(_batch([5.0, 5.0]))
    for m in (4.0, 3.0, 2.0):
        race.ask()
        race.tell([_batch([m, m])])
    assert race.best_iterate() == (5.0, ("policy", 0))


def test_a_batch_without_an_ended_episode_is_not_an_iterate():
    """A batch in which no episode ended has no return to rank it by: it is skipped, and with
    none at all there is no best iterate (the learner's report stands)."""
    race = Race([_Walk()], max_batches=3)
    race.tell_shared(_batch([]))
    race.ask()
    race.tell([_batch([])])
    assert race.best_iterate() is None
    race.ask()
    race.tell([_batch([7.0])])
    assert race.best_iterate() == (7.0, ("policy", 2))


class _Failing(_Walk):
    """A stub search whose update fails (diverges) at its ``fail_at``-th tell."""

    def __init__(self, fail_at):
        super().__init__()
        self.fail_at = fail_at

    def tell(self, batch):
        super().tell(batch)
        if self.t >= self.fail_at:
            self.stop_reason = "diverged"


def test_a_failed_winner_hands_the_budget_to_the_best_dropped_candidate():
    """Candidate 0 returns most and wins the race, then its learner diverges with budget left:
    candidate 1 (the better of the dropped) continues from its own state until the budget is
    spent, instead of the run ending with the budget unspent."""
    searches = [_Failing(fail_at=6), _Walk(), _Walk()]
    means = {0: 10.0, 1: 5.0, 2: 1.0}
    race = Race(searches, max_batches=20, min_batches=1, deadline=0.3, delta=0.05)
    race.tell_shared(_batch([0.0, 0.0]))
    while not race.done:
        reqs = race.ask()
        race.tell([_batch([means[r.key] - 0.5, means[r.key] + 0.5]) for r in reqs])
    assert race.stop_reason == "max_iter" and race.batches == 20
    assert race.revived and race.revived[0][0] == 1
    rec = race.record()
    assert rec.winner == 1 and rec.dropped_reason[0] == "stopped" and rec.dropped_reason[1] == ""
    assert searches[1].t > searches[2].t  # it went on sampling after the revival
