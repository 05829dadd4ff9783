r"""Model selection by each candidate's own return: a race of candidate searches (ours).

The paper's criterion (eq. 12) scores every candidate on the one batch the current policy
generated. On real tasks that batch cannot show what makes a richer family better, that a good
policy far from the current one is reachable in it: every candidate that contains the
behaviour policy's mean explains the batch equally, so the IC keeps the model that generated
the batch (docs/guides/choosing-models.md). Section 4 of the paper sets fresh samples per model
aside as "hopelessly inefficient"; :class:`Race` spends them, but only on the candidates that
can still win:

1. every candidate is a search of its own (for example a single-model
   :class:`~wlps.search.selecting.SelectingWLPS` with the run's learner), told the shared
   first batch (the zero policy's, which is every candidate's first sample), then sampling its
   own fresh episodes on its own stream (:class:`~wlps.search.driver.Request` ``key``);
2. after each round, every surviving candidate is scored by the mean undiscounted return
   :math:`\bar R_j` of the episodes that ended in its last ``window`` batches, with the
   standard error :math:`s_j = \mathrm{sd}_j / \sqrt{n_j}`;
3. candidate :math:`j` is dropped when its upper bound is below the best lower bound,

   .. math:: \bar R_j + z\, s_j < \max_i \left(\bar R_i - z\, s_i\right),
             \qquad z = \Phi^{-1}\!\left(1 - \frac{\delta}{(K - 1)\, C}\right),

   with :math:`K` candidates and :math:`C` the most checks a race can make. For returns
   whose means do not move, Gaussian means and a best candidate :math:`b`, dropping
   :math:`b` at one check needs :math:`\bar R_i - \bar R_b > z (s_i + s_b)` for some
   :math:`i`, whose probability is at most
   :math:`1 - \Phi(z (s_i + s_b) / \sqrt{s_i^2 + s_b^2}) \le 1 - \Phi(z)`; the union over the
   :math:`K - 1` rivals and the :math:`C` checks bounds the chance that the bounds ever drop
   the best candidate by ``delta`` (:func:`race_z`; the deadline below is a forced choice, not a
   test, and may keep a tied rival instead);
4. a decision is forced once the candidates have spent ``deadline`` of the budget (or when
   the next round would not fit in it), by ``deadline_rule``: "leader" keeps the highest mean;
   "one-se" keeps the smallest survivor (fewest parameters, ``sizes``; ties by order) whose
   mean is within one standard error of the leader's, :math:`\bar R_k \ge \bar R_b - s_b`,
   the one-standard-error rule of model selection (Breiman et al. 1984; Hastie, Tibshirani
   and Friedman, *Elements of Statistical Learning*, sec. 7.10): when the returns cannot tell
   the survivors apart, the simplest is kept, as the paper's IC would. The others are dropped
   with reason "deadline". With a ``probe``, the deadline scores the survivors instead by
   episodes of their deterministic policy (the mean action, what a run reports and evaluates;
   the same seeded episodes for every survivor), which a training return under exploration
   noise can misjudge. "one-se" then ranks them by the probe means, with the larger of the
   leader's probe SE and its training-window SE as the tolerance: a difference of
   deterministic returns that the training returns cannot resolve (say, small and nearly
   noise-free action costs where no policy reaches a goal yet) is a tie, and a tie keeps the
   simplest. The probe's env steps count in the run's samples and are taken out of the budget
   in whole batches;
5. the one candidate left continues from its own state (its learner is not restarted) until
   the budget is spent; if its search fails first (a diverged or ill-conditioned update), the
   dropped candidate with the highest last score takes its place, from its own state. Every
   env step of every candidate counts in the run's samples.

Budget. ``max_batches`` batches in all, the shared first batch counted once; a round costs
one batch per surviving candidate. A race of one candidate is that candidate's run exactly
(one batch per round until ``max_batches``), so the paper's selection (one ``SelectingWLPS``
over all models, criterion "ic") is a one-candidate race too.

What a race does not see: its scores are training returns, under the exploration noise of
each candidate's learner, and learning curves move, so a candidate that learns slowly but
would end higher can be dropped; ``min_batches`` and ``window`` bound how early.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validation import Interval, OneOf, ParameterError, check
from .driver import Request

__all__ = ["Race", "RaceRecord", "race_z", "window_score", "one_se_choice", "DROP_REASONS", "DEADLINE_RULES"]

#: Why a candidate left the race ("" while it runs or if it won).
DROP_REASONS = ("", "bounds", "deadline", "stopped")

#: How the deadline chooses among the survivors (module docstring, step 4).
DEADLINE_RULES = ("leader", "one-se")


def race_z(delta: float, n_candidates: int, n_checks: int) -> float:
    r"""The bound multiplier :math:`z = \Phi^{-1}(1 - \delta / ((K - 1) C))` (module
    docstring, step 3); 0 for a single candidate (nothing is compared)."""
    from scipy.stats import norm

    check("delta", delta, Interval(0.0, 1.0, closed="neither"))
    if n_candidates < 2:
        return 0.0
    return float(norm.isf(delta / ((n_candidates - 1) * max(int(n_checks), 1))))


def window_score(returns) -> tuple[float, float, int]:
    """``(mean, se, n)`` of the episode returns of a window (NaN mean and inf se with fewer
    than two episodes: such a candidate cannot be compared yet)."""
    r = np.asarray(returns, dtype=float)
    if r.size < 2:
        return (float(r.mean()) if r.size else math.nan), math.inf, int(r.size)
    return float(r.mean()), float(r.std(ddof=1) / math.sqrt(r.size)), int(r.size)


def one_se_choice(means, ses, sizes) -> int:
    """The index the one-standard-error rule keeps: of the candidates whose mean is at least
    the best mean minus the best's standard error, the one of fewest ``sizes`` (the first of
    them on a tie). NaN means never qualify; with no finite mean, the first smallest."""
    m, s, z = (np.asarray(a, dtype=float) for a in (means, ses, sizes))
    ok = np.isfinite(m)
    if not ok.any():
        return int(np.flatnonzero(z == z.min())[0])
    b = int(np.nanargmax(np.where(ok, m, -np.inf)))
    within = ok & (m >= m[b] - s[b])
    return int(np.flatnonzero(within & (z == z[within].min()))[0])


@dataclass(frozen=True)
class RaceRecord:
    """What a race did, round by round (``R`` rounds, ``K`` candidates).

    Attributes
    ----------
    names : tuple of str
    mean, se : ndarray (R, K)
        Each candidate's window score after each round (NaN once it has left).
    n : ndarray (R, K) of int  -- episodes in that window.
    steps : ndarray (R, K) of int  -- env steps the candidate has taken so far (the shared
        first batch not included).
    batch_return : ndarray (R, K)
        Mean return of the episodes that ended in the candidate's batch of that round (NaN:
        none ended, or it did not sample).
    leader : ndarray (R,) of int  -- the highest mean among the survivors after each round.
    dropped_round : ndarray (K,) of int  -- the round after which it left (-1: never).
    dropped_reason : tuple of str  -- :data:`DROP_REASONS`.
    dropped_steps : ndarray (K,) of int  -- the run's env steps when it left (-1: never).
    decided_steps : int  -- the run's env steps when one candidate was left (-1: never).
    winner : int  -- the candidate whose search the run reports.
    z, delta : float  -- the bound multiplier and the error rate it was set from.
    deadline_rule : str  -- :data:`DEADLINE_RULES`: how the deadline chose.
    probe_mean, probe_se : ndarray (K,) or None
        The deadline's probe scores of the survivors (NaN for the others; None: no probe ran).
    probe_n : ndarray (K,) of int or None  -- the probe's episodes per candidate.
    probe_steps : int  -- the probe's env steps (in ``steps`` of each probed candidate too).
    probe_batches : int  -- batches of the budget the probe took.
    """

    names: tuple
    mean: np.ndarray
    se: np.ndarray
    n: np.ndarray
    steps: np.ndarray
    batch_return: np.ndarray
    leader: np.ndarray
    dropped_round: np.ndarray
    dropped_reason: tuple
    dropped_steps: np.ndarray
    decided_steps: int
    winner: int
    z: float
    delta: float
    deadline_rule: str = "one-se"
    probe_mean: np.ndarray | None = None
    probe_se: np.ndarray | None = None
    probe_n: np.ndarray | None = None
    probe_steps: int = 0
    probe_batches: int = 0

    def deadline_leader(self) -> str | None:
        """The candidate of the highest mean in the round the deadline decided (the one
        ``deadline_rule="leader"`` would have kept), or None if no deadline decided."""
        at = [r for r, why in zip(self.dropped_round, self.dropped_reason) if why == "deadline"]
        if not at or not np.isfinite(self.mean[at[0]]).any():
            return None
        return self.names[int(np.nanargmax(self.mean[at[0]]))]

    def to_dict(self) -> dict:
        """JSON data (run.json's ``race``)."""
        nan = lambda a: [[None if not np.isfinite(v) else float(v) for v in row] for row in a]  # noqa: E731
        return {
            "candidates": list(self.names), "z": self.z, "delta": self.delta, "winner": self.names[self.winner],
            "decided_at_env_steps": self.decided_steps, "deadline_rule": self.deadline_rule,
            "deadline_leader": self.deadline_leader(),
            "probe": None if self.probe_mean is None else {
                "mean": nan([self.probe_mean])[0], "se": nan([self.probe_se])[0],
                "episodes": self.probe_n.tolist(), "env_steps": int(self.probe_steps),
                "budget_batches": int(self.probe_batches)},
            "dropped": [{"name": nm, "round": int(r), "reason": why, "env_steps": int(s)}
                        for nm, r, why, s in zip(self.names, self.dropped_round, self.dropped_reason,
                                                 self.dropped_steps) if why],
            "rounds": [{"round": t, "leader": self.names[int(self.leader[t])],
                        "mean": nan(self.mean[t:t + 1])[0], "se": nan(self.se[t:t + 1])[0],
                        "episodes": self.n[t].tolist(), "candidate_env_steps": self.steps[t].tolist(),
                        "batch_return": nan(self.batch_return[t:t + 1])[0]}
                       for t in range(self.mean.shape[0])],
        }


class Race:
    """Race candidate searches on their own returns; the winner continues (module docstring).

    Parameters
    ----------
    searches : sequence of searches
        The candidates (:class:`~wlps.search.driver.Search`); ``searches[k]`` samples on
        stream ``k``.
    max_batches : int >= 1
        The budget in batches, every candidate's counted, the shared first batch once.
    names : sequence of str, optional
    delta : float in (0, 1)
        The chance the race may drop the best candidate, for returns whose means do not move
        (module docstring, step 3).
    window : int >= 1
        Batches of a candidate whose episodes score it.
    min_batches : int >= 1
        Own batches every survivor has sampled before the first check.
    deadline : float in (0, 1]
        Share of ``max_batches`` after which a survivor is kept by ``deadline_rule``.
    deadline_rule : {"leader", "one-se"}
        Which survivor the deadline keeps (module docstring, step 4).
    sizes : sequence of int, optional
        Each candidate's number of parameters (the "one-se" rule's simplicity); default: the
        declared order, the first simplest.
    probe : callable, optional
        ``probe(k, search) -> (returns, env_steps)``: episodes of candidate ``k``'s
        deterministic policy (its ``search.result()``), on the same seeded episodes for every
        candidate; the deadline scores the survivors by them (module docstring, step 4). Its
        env steps are taken out of the budget in whole batches of the shared first batch's size
        (a probe dearer than the budget left ends the race after it).

    Notes
    -----
    ``ask()`` returns a list of :class:`~wlps.search.driver.Request`, one per survivor that
    has not stopped; ``tell(batches)`` takes them in that order. Each batch should carry its
    sampler's ``episode_returns`` and ``env_steps`` (:class:`~wlps.rollout.VectorEnvSampler`
    sets both); :meth:`tell_shared` tells every candidate the one first batch.
    """

    def __init__(self, searches, *, max_batches: int, names=None, delta: float = 0.05, window: int = 2,
                 min_batches: int = 2, deadline: float = 0.35, deadline_rule: str = "one-se", sizes=None,
                 probe=None):
        self.searches = list(searches)
        K = len(self.searches)
        if not K:
            raise ParameterError("searches must hold at least one candidate search; got none.")
        check("max_batches", max_batches, Interval(1, None, integer=True))
        check("window", window, Interval(1, None, integer=True))
        check("min_batches", min_batches, Interval(1, None, integer=True))
        check("deadline", deadline, Interval(0.0, 1.0, closed="right"))
        check("deadline_rule", deadline_rule, OneOf(DEADLINE_RULES))
        self.names = tuple(names) if names is not None else tuple(f"candidate {k}" for k in range(K))
        if len(self.names) != K:
            raise ParameterError(f"names must name the {K} candidates; got {len(self.names)}.")
        self.max_batches, self.window, self.min_batches, self.deadline = int(max_batches), window, min_batches, deadline
        self.deadline_rule = deadline_rule
        if sizes is None:
            sizes = range(K)
        self.sizes = np.asarray(list(sizes), dtype=np.int64)
        if self.sizes.shape != (K,):
            raise ParameterError(f"sizes must give the {K} candidates' parameter counts; got {self.sizes.size}.")
        self.delta = float(delta)
        if probe is not None and not callable(probe):
            raise ParameterError(f"probe must be a callable probe(k, search) -> (returns, env_steps); got {probe!r}.")
        self.probe = probe
        self._probe = None        # (mean, se, n) arrays once the deadline probed
        self._probe_steps = self._probe_batches = 0
        self._unit = None         # env steps of a batch (the first told), the probe's budget unit
        # the most checks a race makes: every round after the first min_batches, while >= 2 survive
        self.z = race_z(delta, K, max(1, (self.max_batches - 1) // 2 - min_batches + 1))
        self.alive = np.ones(K, dtype=bool)
        self.batches = 0          # of the budget, all candidates, the shared batch once
        self.env_steps = 0        # every env step of every candidate
        self._own = np.zeros(K, dtype=np.int64)        # own batches per candidate
        self._cand_steps = np.zeros(K, dtype=np.int64)
        self._returns: list[list[np.ndarray]] = [[] for _ in range(K)]  # per own batch
        self._rows: list[dict] = []
        self._dropped = {}        # k -> (round, reason, env steps)
        self._decided = -1 if K > 1 else 0
        self.stop_reason: str | None = None
        self._asked: list[int] = []
        self._asked_policy: list = []
        #: (candidate, env steps) of each dropped candidate brought back when the survivor failed
        self.revived: list = []
        # per candidate: (mean episode return of a batch, the policy that drew it)
        self._iterates: list[list[tuple]] = [[] for _ in range(K)]

    # ------------------------------------------------------------------ the protocol
    @property
    def probe_steps(self) -> int:
        """Env steps the deadline's probe took (0 until it runs, or without a probe)."""
        return int(self._probe_steps)

    @property
    def done(self) -> bool:
        return self.stop_reason is not None

    @property
    def winner(self) -> int:
        """The leader: the only survivor, else the survivor with the highest window mean."""
        live = np.flatnonzero(self.alive)
        if live.size == 1:
            return int(live[0])
        means = np.array([window_score(self._window(k))[0] for k in live])
        if not np.isfinite(means).any():
            return int(live[0])
        return int(live[np.nanargmax(means)])

    def ask(self) -> list:
        self._asked = [k for k in np.flatnonzero(self.alive) if not self.searches[k].done]
        self._asked_policy = [self.searches[k].ask() for k in self._asked]
        return [Request(p, int(k)) for k, p in zip(self._asked, self._asked_policy)]

    def tell_shared(self, batch) -> None:
        """Tell every candidate the one first batch (counted once in the budget and the steps);
        it was drawn with every candidate's first ``ask()``."""
        r = _returns(batch)
        for k, s in enumerate(self.searches):
            if r.size:
                self._iterates[k].append((float(r.mean()), s.ask()))
            s.tell(batch)
        self.batches += 1
        self.env_steps += _steps(batch)
        self._unit = self._unit or _steps(batch)
        self._after_round(shared=True, rets=dict.fromkeys(range(len(self.searches)), r))

    def tell(self, batches) -> None:
        if len(batches) != len(self._asked):
            raise ParameterError(f"tell needs one batch per request of the last ask ({len(self._asked)}); "
                                 f"got {len(batches)}.")
        rets = {}
        for k, b, policy in zip(self._asked, batches, self._asked_policy):
            if b is None:                       # its sampling diverged: it leaves the race
                self.searches[k].stop_diverged("sampling diverged")
                r = np.empty(0)
            else:
                self.searches[k].tell(b)
                r = _returns(b)
                if r.size:
                    self._iterates[k].append((float(r.mean()), policy))
                n = _steps(b)
                self._cand_steps[k] += n
                self.env_steps += n
                self._unit = self._unit or n
            self._own[k] += 1
            self.batches += 1
            rets[k] = r
            self._returns[k].append(r)
        self._after_round(shared=False, rets=rets)

    def stop_diverged(self, why: str) -> None:
        """Stop the whole race (a driver's call; a diverged candidate's batch is told as None
        instead, and only that candidate leaves)."""
        for k in np.flatnonzero(self.alive):
            self.searches[k].stop_diverged(why)
        self.stop_reason = "diverged"

    # ------------------------------------------------------------------ the rule
    def _window(self, k) -> np.ndarray:
        w = self._returns[k][-self.window:]
        return np.concatenate(w) if w else np.empty(0)

    def _drop(self, k, why) -> None:
        if self.alive[k]:
            self.alive[k] = False
            self._dropped[int(k)] = (len(self._rows), why, self.env_steps)  # the round being recorded
            if self.alive.sum() == 1 and self._decided < 0:
                self._decided = self.env_steps

    def _after_round(self, *, shared: bool, rets: dict) -> None:
        K = len(self.searches)
        for k in np.flatnonzero(self.alive):          # a candidate whose search failed leaves
            if self.searches[k].done and self.searches[k].stop_reason not in ("max_iter", "converged"):
                if self.alive.sum() > 1:
                    self._drop(k, "stopped")
        live = np.flatnonzero(self.alive)
        scores = {k: window_score(self._window(k)) for k in live}
        if not shared and live.size > 1 and self._own[live].min() >= self.min_batches:
            # no episode ended in any survivor's window (episodes longer than a window's
            # batches): nothing to compare yet
            lower = max((m - self.z * s for m, s, _ in scores.values() if np.isfinite(m)), default=-math.inf)
            for k in live:
                m, s, _ = scores[k]
                if np.isfinite(m) and m + self.z * s < lower:
                    self._drop(k, "bounds")
        live = np.flatnonzero(self.alive)
        # the next round must fit in the budget after the shared batch too (then no own return
        # is known and the first survivor is kept); the deadline counts own rounds only
        if live.size > 1 and (self.batches + live.size > self.max_batches
                              or (not shared and self.batches >= self.deadline * self.max_batches)):
            at_deadline = not shared and self.batches >= self.deadline * self.max_batches
            judged = self._probe_round(live) if at_deadline and self.probe is not None else scores
            if self.deadline_rule == "one-se" and not shared:
                tol = np.array([judged[k][1] for k in live])
                if judged is not scores:  # a probe difference the training returns cannot resolve is a tie
                    tol = np.fmax(tol, [scores[k][1] for k in live])
                best = int(live[one_se_choice([judged[k][0] for k in live], tol, self.sizes[live])])
            elif judged is not scores:  # the leader of the probe
                means = np.array([judged[k][0] for k in live])
                best = int(live[np.nanargmax(means)]) if np.isfinite(means).any() else int(live[0])
            else:
                best = self.winner
            for k in live:
                if k != best:
                    self._drop(k, "deadline")
        mean, se, n = np.full(K, np.nan), np.full(K, np.nan), np.zeros(K, dtype=np.int64)
        for k, (m, s, c) in scores.items():
            mean[k], se[k], n[k] = m, s, c
        br = np.full(K, np.nan)
        for k, r in rets.items():
            if r.size:
                br[k] = float(r.mean())
        self._rows.append({"mean": mean, "se": se, "n": n, "steps": self._cand_steps.copy(),
                           "batch_return": br, "leader": self.winner})
        live = np.flatnonzero(self.alive)
        if (live.size == 1 and self.searches[live[0]].done and self.batches < self.max_batches
                and self.searches[live[0]].stop_reason not in ("max_iter", "converged")):
            self._revive(int(live[0]))
            live = np.flatnonzero(self.alive)
        if self.batches >= self.max_batches:
            self.stop_reason = "max_iter"
        elif all(self.searches[k].done for k in live):
            self.stop_reason = self.searches[self.winner].stop_reason or "max_iter"

    def _probe_round(self, live) -> dict:
        """Score the survivors ``live`` by episodes of their deterministic policy (``probe``),
        count its env steps and take them out of the budget; ``{k: (mean, se, n)}``."""
        K = len(self.searches)
        mean, se, n = np.full(K, np.nan), np.full(K, np.nan), np.zeros(K, dtype=np.int64)
        out, total = {}, 0
        for k in live:
            returns, steps = self.probe(int(k), self.searches[k])
            out[k] = window_score(returns)
            mean[k], se[k], n[k] = out[k]
            self._cand_steps[k] += int(steps)
            total += int(steps)
        self.env_steps += total
        self._probe_steps += total
        self._probe_batches = -(-total // self._unit) if self._unit else 0
        self.batches += self._probe_batches
        self._probe = (mean, se, n)
        return out

    def _revive(self, failed: int) -> None:
        """The last survivor's search failed (diverged, ill-conditioned) with budget left: the
        dropped candidate with the highest last window mean whose search can go on takes its
        place, from its own state, so that the budget is not lost with the failed learner."""
        back = [k for k, (_, why, _) in self._dropped.items() if why != "stopped" and not self.searches[k].done]
        if not back:
            return
        means = [window_score(self._window(k))[0] for k in back]
        k = back[int(np.nanargmax(means))] if np.isfinite(means).any() else back[0]
        self.alive[failed] = False
        self._dropped[failed] = (len(self._rows) - 1, "stopped", self.env_steps)
        self.alive[k] = True
        del self._dropped[k]
        self.revived.append((k, self.env_steps))

    # ------------------------------------------------------------------ results
    def record(self) -> RaceRecord:
        K = len(self.searches)
        rows = self._rows
        stack = lambda key, dt: (np.array([r[key] for r in rows], dtype=dt) if rows  # noqa: E731
                                 else np.empty((0, K), dtype=dt))
        dr = np.full(K, -1, dtype=np.int64)
        ds = np.full(K, -1, dtype=np.int64)
        why = [""] * K
        for k, (r, reason, s) in self._dropped.items():
            dr[k], why[k], ds[k] = r, reason, s
        return RaceRecord(self.names, stack("mean", float), stack("se", float), stack("n", np.int64),
                          stack("steps", np.int64), stack("batch_return", float),
                          np.array([r["leader"] for r in rows], dtype=np.int64), dr, tuple(why), ds,
                          int(self._decided), self.winner, self.z, self.delta, self.deadline_rule,
                          *(self._probe or (None, None, None)), int(self._probe_steps), int(self._probe_batches))

    def result(self):
        """The winner's result (its search's ``result()``)."""
        return self.searches[self.winner].result()

    def best_iterate(self):
        """``(mean return, policy)`` of the winner's batch with the highest mean episode return
        (the shared first batch included), or None if none of its batches saw an episode end:
        the policy to report when the last iterate may have lost what an earlier one found."""
        its = self._iterates[self.winner]
        return max(its, key=lambda t: t[0]) if its else None


def _returns(batch) -> np.ndarray:
    r = getattr(batch, "episode_returns", None)
    return np.asarray(r if r is not None else (), dtype=float)


def _steps(batch) -> int:
    s = getattr(batch, "env_steps", None)
    return int(batch.n if s is None else s)
