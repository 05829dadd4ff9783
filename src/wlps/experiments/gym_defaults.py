"""Per-task defaults of ``wlps run``: the settings a Gymnasium task trains with when a flag is not given.

Every entry was chosen on *tuning* seeds and records them; the evaluation seeds 0-4 (the ones
``docs/gymnasium.md`` reports) are never used to choose anything. A flag given on the command
line (or a field given to :meth:`wlps.experiments.gym_run.GymRunConfig.for_task`) overrides the
entry; a task without an entry trains with :data:`GENERIC`.

Adding a task is one entry in :data:`TASK_DEFAULTS`, keyed by its Gymnasium id::

    "Pendulum-v1": TaskDefaults(
        policy="gaussian", features="poly:1-2,rbf:16-64", learner="recommended",
        iterations=100, samples=2000, beta=0.95,
        options={"variance": 1.0, "kappa": 3.5},
        tuning_seeds=(100, 101, 102, 103, 104),
        note="how it was chosen, in one line (the grid and the rule)"),

``options`` are the learner options of :data:`wlps.experiments.gym_run.OPTIONS` (the driver
refuses any other key); ``samples * iterations`` is the training budget in env steps (the
driver counts every step, autoreset steps of a vector env included).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["TaskDefaults", "TASK_DEFAULTS", "GENERIC", "defaults_for"]


@dataclass(frozen=True)
class TaskDefaults:
    """The settings of one task. See the module docstring for how entries are chosen.

    Attributes
    ----------
    policy : {"auto", "gaussian", "softmax"}
    features : str
        A :func:`wlps.features.feature_families` spec; the IC chooses among its candidates.
    learner : {"paper", "recommended"}
    iterations, samples : int
        Iterations and env steps per iteration.
    criterion : {"ic", "wll"}
    beta : float
        Discount of Q^beta.
    options : dict
        Learner options (:data:`wlps.experiments.gym_run.OPTIONS`).
    tuning_seeds : tuple of int
        The training seeds the choice was made on (never 0-4).
    note : str
        How the entry was chosen, in one line.
    """

    policy: str = "auto"
    features: str = "poly:1"
    learner: str = "paper"
    iterations: int = 25
    samples: int = 2000
    criterion: str = "ic"
    beta: float = 0.99
    options: dict = field(default_factory=dict)
    tuning_seeds: tuple = ()
    note: str = ""


#: A task without an entry: a linear policy first, the paper's learner on rank weights.
GENERIC = TaskDefaults(note="no per-task entry: the generic defaults, tuned on nothing")

#: Gymnasium id -> :class:`TaskDefaults`.
TASK_DEFAULTS: dict = {
    # ---------------------------------------------------------------- discrete actions
    "CartPole-v1": TaskDefaults(
        policy="softmax", features="poly:1-2,rbf:16-32,fourier:16-32", learner="paper",
        iterations=24, samples=2000, beta=0.99, options={"weighting": "exp", "ess_target": 0.25},
        tuning_seeds=tuple(range(100, 133)),
        note="grid weighting rank|exp x (24x2000, 48x1000, 16x3000) x beta .99|.95 on poly:1 alone, "
             "30 evaluation episodes, seeds 100-112: exp at 24 x 2000 the only cell >= 475 on all 13 "
             "(rank: 4 of 13 below 320); then ESS target 0.5 | 0.25 on seeds 113-132: 1 of 20 below "
             "475 each, lowest 288.1 | 426.1, so 0.25 (rule: fewest below 475, then the highest "
             "lowest); 24 x 2000 keeps every counted step under 50 000; the IC picked poly:1 on "
             "every iteration it was run"),
    # ---------------------------------------------------------------- continuous actions
    "MountainCarContinuous-v0": TaskDefaults(
        policy="gaussian", features="poly:1-2,rbf:16-32", learner="paper",
        iterations=25, samples=3996, beta=0.99, options={"weighting": "exp", "variance": 2.0},
        tuning_seeds=(100, 101, 102, 103, 104),
        note="25 x 3996 = 99 900 env steps (4 episodes of 999 per iteration); on tuning seeds "
             "100-102 (20 evaluation episodes) recommended (var 1) 61.8/56.1/-260.9, paper+rank "
             "93.0/-0.0/98.0, paper+exp 95.1/92.9/-0.9; on 100-104 paper+exp with variance 2 "
             "reached the goal in all 5 (min 87.2) against 4 of 5 with variance 1: the largest minimum"),
    # continuous-action tasks of the "continuous" developer go here (Pendulum-v1,
    # InvertedPendulum-v5, Swimmer-v5), one entry each, in the pattern of the module docstring
}


def defaults_for(env_id: str) -> TaskDefaults:
    """The entry of ``env_id``, or :data:`GENERIC`."""
    return TASK_DEFAULTS.get(env_id, GENERIC)
