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
        iterations=24, samples=2000, beta=0.99, options={"weighting": "exp"},
        tuning_seeds=tuple(range(100, 113)),
        note="grid weighting rank|exp x (24x2000, 48x1000, 16x3000) x beta .99|.95 on poly:1 alone, "
             "30 evaluation episodes: exp at 24 x 2000 was the only cell >= 475 on all 13 tuning "
             "seeds (min 498.8; rank: 4 of 13 below 320); 24 x 2000 keeps every counted step "
             "(autoreset steps too) under 50 000; the IC picked poly:1 on every iteration it was run"),
    # ---------------------------------------------------------------- continuous actions
    "MountainCarContinuous-v0": TaskDefaults(
        policy="gaussian", features="poly:1-2,rbf:16-32", learner="recommended",
        iterations=50, samples=4000, beta=0.99, options={"variance": 1.0},
        tuning_seeds=(100, 101, 102),
        note="placeholder until tuned: see docs/gymnasium.md"),
    # continuous-action tasks of the "continuous" developer go here (Pendulum-v1,
    # InvertedPendulum-v5, Swimmer-v5), one entry each, in the pattern of the module docstring
}


def defaults_for(env_id: str) -> TaskDefaults:
    """The entry of ``env_id``, or :data:`GENERIC`."""
    return TASK_DEFAULTS.get(env_id, GENERIC)
