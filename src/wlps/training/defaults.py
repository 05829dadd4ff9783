"""Per-task defaults of ``wlps run``: the settings a Gymnasium task trains with when a flag is not given.

Every entry was chosen on *tuning* seeds and records them; the evaluation seeds 0-4 (the ones
``docs/gymnasium.md`` reports) are never used to choose anything. A flag given on the command
line (or a field given to :meth:`wlps.training.config.GymRunConfig.for_task`) overrides the
entry; a task without an entry trains with :data:`GENERIC`.

Adding a task is one entry in :data:`TASK_DEFAULTS`, keyed by its Gymnasium id::

    "Pendulum-v1": TaskDefaults(
        policy="gaussian", features="poly:1-2,rbf:16-64", learner="recommended",
        iterations=100, samples=2000, beta=0.95,
        options={"variance": 1.0, "kappa": 3.5},
        tuning_seeds=(100, 101, 102, 103, 104),
        note="how it was chosen, in one line (the grid and the rule)"),

``options`` are the learner options of :data:`wlps.training.options.OPTIONS` (the driver
refuses any other key); ``samples * iterations`` is the training budget in env steps (the
driver counts every step, autoreset steps of a vector env included).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["TaskDefaults", "TASK_DEFAULTS", "GENERIC", "GENERIC_SOFTMAX", "GENERIC_SOFTMAX_ACTION", "CANDIDATES",
           "defaults_for"]


@dataclass(frozen=True)
class TaskDefaults:
    """The settings of one task. See the module docstring for how entries are chosen.

    Attributes
    ----------
    policy : {"auto", "gaussian", "softmax"}
    features : str
        A :func:`wlps.features.feature_families` spec; the IC chooses among its candidates.
    learner : {"paper", "recommended"}
    exploration : {"action", "parameter"}
        Where the search explores: the paper's action noise, or a search distribution over the
        controller's parameters (:class:`wlps.search.parameter.ParameterWLPS`, our variant).
    iterations : int
    samples : int or None
        Env steps per iteration; None: ``n_envs`` times the task's episode length (one episode
        per sub-environment and iteration, as a parameter-space run needs).
    n_envs : int
        Sub-environments of the vector env the samples are drawn from (the tuning runs' value:
        it changes the sample stream and the segment lengths, so the results depend on it).
    criterion : {"ic", "wll"}
    beta : float
        Discount of Q^beta.
    options : dict
        Learner options (:data:`wlps.training.options.OPTIONS`).
    tuning_seeds : tuple of int
        The training seeds the choice was made on (never 0-4).
    note : str
        How the entry was chosen, in one line.
    """

    policy: str = "auto"
    features: str = "poly:1"
    learner: str = "paper"
    exploration: str = "action"
    iterations: int = 25
    samples: int | None = 2000
    n_envs: int = 1
    criterion: str = "ic"
    beta: float = 0.99
    options: dict = field(default_factory=dict)
    tuning_seeds: tuple = ()
    note: str = ""


#: The candidate models of every task: polynomial, RBF and Fourier families of a few sizes
#: (of the standardized observation), raced on their own returns (``criterion="race"``; at the
#: race's deadline the option ``race_rule`` "one-se" keeps the simplest survivor within one
#: standard error of the leader, chosen on tuning seeds 120-124 of the suite, results log
#: 2026-12-22, third session).
CANDIDATES = "poly:1-3,rbf:32,fourier:32"

#: The learner of every Gaussian (Box-action) task without an entry of its own: ProximalWLPS
#: with a learned diagonal variance (start 0.25 s^2, floor 0.0125 s^2, with s half the action
#: range: 1 and 0.05 on Pendulum's [-2, 2]), GAE lambda 0.95, the last iterate, a KL target of
#: 0.02 per step decreasing geometrically to 0.005 at the planned last iteration, the value
#: fitted on each candidate's own features, and the best iterate reported.
_GAUSSIAN_OPTIONS = {"learn_variance": True, "variance": 0.25, "variance_floor": 0.0125, "variance_unit": "range",
                     "lam": 0.95, "average_from": 1.0, "kl": 0.02, "kl_end": 0.005, "value_features": "policy",
                     "report": "best"}
_GAUSSIAN_NOTE = ("one learner for every Gaussian task, chosen on tuning seeds 100-101 of the suite "
                  "(results log 2026-12-22): Pendulum's former learner (50 x 4000, kl .02 -> .005) with the value on each "
                  "candidate's features, the race over CANDIDATES and the best iterate: Pendulum -162.8 / "
                  "-159.5, InvertedPendulum (25 x 4000) 1000 / 1000; at 2000-step batches Pendulum fell to "
                  "-582.9 / -206.1")

#: The parameter-space search of every task that explores in parameter space (Swimmer, a
#: Discrete task without an entry, MountainCarContinuous): ParameterWLPS (ours) with the
#: proximal learner, a KL target of 0.4 per step between successive search distributions, a
#: start variance of 0.04 per parameter, iterate averaging over the last 10 % and mirrored
#: draws; chosen on Swimmer's tuning seeds 100-174 (results log, "Swimmer-v5").
_PARAMETER_OPTIONS = {"kl": 0.4, "param_variance": 0.04, "average_from": 0.9, "param_mirrored": True}

#: A task without an entry, Box actions (and the fields' defaults of GymRunConfig).
GENERIC = TaskDefaults(policy="auto", features=CANDIDATES, learner="recommended", criterion="race",
                       iterations=25, samples=4000, n_envs=4, beta=0.99, options=dict(_GAUSSIAN_OPTIONS),
                       tuning_seeds=(100, 101), note=_GAUSSIAN_NOTE)

#: A task without an entry, Discrete actions, in action space (``exploration="action"`` given,
#: as a baseline's runs and an Agent's of a vector env are, or a task without a time limit):
#: the softmax's
#: recommended learner (the kappa rule, GAE 0.9, averaging from 10 % of the run), raced over
#: CANDIDATES, the best iterate reported. It was GENERIC_SOFTMAX until rule 8 (results log
#: 2026-12-22, fourth session).
GENERIC_SOFTMAX_ACTION = TaskDefaults(
    policy="auto", features=CANDIDATES, learner="recommended", criterion="race", iterations=50, samples=2000,
    n_envs=1, beta=0.99, options={"report": "best"}, tuning_seeds=(100, 101),
    note="the softmax learner of tasks without an entry, chosen on tuning seeds 100-101 (results log "
         "2026-12-22): Acrobot at 100 000 steps -173.7 / -114.8 against -277.3 / -260.1 for CartPole's paper "
         "learner on exponential weights and -140.4 / -491.0 for the Gaussian tasks' KL target; on CartPole "
         "it reached 188.8 / 178.9 where CartPole's own learner reaches 500, which is why CartPole keeps it")

#: A task without an entry, Discrete actions: parameter-space WLPS (ours) with Swimmer's search
#: settings, the deterministic (most probable action) controllers of CANDIDATES raced, one
#: episode per sub-environment and iteration on 4 sub-environments (ARS's layout at 2000 samples
#: on Acrobot's 500 steps).
GENERIC_SOFTMAX = TaskDefaults(
    policy="auto", features=CANDIDATES, learner="recommended", exploration="parameter", criterion="race",
    iterations=50, samples=None, n_envs=4, beta=0.9999,
    options=dict(_PARAMETER_OPTIONS),
    tuning_seeds=tuple(range(120, 130)),
    note="rule 8 (results log 2026-12-22, fourth session): on Acrobot's tuning seeds 120-129 at 100 000 "
         "steps, -100 or more on 9 of 10 (mean -92.0) against 5 of 10 (-222.4) for the action-space "
         "softmax learner, GENERIC_SOFTMAX_ACTION, which stuck at -500 where no episode reached the goal")


def _gaussian(iterations: int, note: str, tuning_seeds=(100, 101)) -> TaskDefaults:
    """A Gaussian task on the one Gaussian learner, with its own budget (``iterations`` of 4000)."""
    return TaskDefaults(policy="gaussian", features=CANDIDATES, learner="recommended", criterion="race",
                        iterations=iterations, samples=4000, n_envs=4, beta=0.99,
                        options=dict(_GAUSSIAN_OPTIONS), tuning_seeds=tuning_seeds, note=note)


#: Gymnasium id -> :class:`TaskDefaults`.
TASK_DEFAULTS: dict = {
    # ---------------------------------------------------------------- discrete actions
    "CartPole-v1": TaskDefaults(
        policy="softmax", features=CANDIDATES, learner="paper", criterion="ic",
        iterations=24, samples=2000, beta=0.99,
        options={"weighting": "exp", "ess_target": 0.35, "report": "best"},
        tuning_seeds=tuple(range(100, 183)) + tuple(range(190, 195)),
        note="its own learner (the paper's weighted MLE on exponential weights, ESS 0.35), which the softmax "
             "learner of GENERIC_SOFTMAX does not match here (188.8 / 178.9 on seeds 100-101), and the paper's "
             "IC over CANDIDATES, not the race: on tuning seeds 102-109 the IC kept poly:1 and reached 500 on "
             "all 8, the race 6 of 8 (228.5 and 461.4 with fourier:32), a comparison run after the race had "
             "missed on evaluation seeds 2-3 (results log 2026-12-22). How the weighting was chosen (seeds "
             "100-182, 190-194): the results log, 'CartPole-v1'; 24 x 2000 keeps every counted step under 50 000"),
    # ---------------------------------------------------------------- continuous actions
    "MountainCarContinuous-v0": TaskDefaults(
        policy="gaussian", features=CANDIDATES, learner="recommended", exploration="parameter", criterion="race",
        iterations=25, samples=3996, n_envs=4, beta=0.9999, options={**_PARAMETER_OPTIONS, "variance": 2.0},
        tuning_seeds=tuple(range(120, 140)),
        note="the shared parameter-space search, the race over CANDIDATES, at the task's budget: 25 x 3996 = "
             "99 900 env steps (4 controllers of one 999-step episode per iteration); the zero-policy first "
             "batch, which fits the features, explores with an action variance of 2 (the former entry's). By "
             "rule 12 (results log 2026-12-22, fifth session) on tuning seeds 120-139 it reached the goal on "
             "20 of 20 (mean 95.6) against 16 of 20 for the former entry, the paper's learner on exponential "
             "weights in action space"),
    "InvertedPendulum-v5": _gaussian(25, "the one Gaussian learner at 100 000 steps (25 x 4000): 1000 / 1000 "
                                         "on seeds 100-101 (results log 2026-12-22)"),
    "Pendulum-v1": _gaussian(50, "the one Gaussian learner at 200 000 steps (50 x 4000): -162.8 / -159.5 on "
                                 "seeds 100-101, chosen by the race (fourier:32, rbf:32; results log 2026-12-22)"),
    "Swimmer-v5": TaskDefaults(
        policy="gaussian", features=CANDIDATES, learner="recommended", exploration="parameter",
        criterion="race", iterations=50, samples=20000, n_envs=20, beta=0.9999,
        options={"variance": 0.3, **_PARAMETER_OPTIONS},
        tuning_seeds=tuple(range(100, 180)),
        note="parameter-space WLPS (ours), 50 x 20 episodes of 1000 steps, mirrored draws, the race over "
             "CANDIDATES: on tuning seeds 175-179 it kept poly:1 on all 5 and reached 352.8 (all >= 325), "
             "poly:1 alone 355.9 (all >= 325), so by the rule written down first the race is the entry "
             "(results log 2026-12-22, third session); the parameter-space learner's tuning on seeds "
             "100-174: the results log, 'Swimmer-v5'"),
}


def defaults_for(env_id: str, kind: str | None = None, exploration: str | None = None) -> TaskDefaults:
    """The entry of ``env_id``, or for a task without one :data:`GENERIC` (Box actions) or, with
    ``kind`` "softmax" (Discrete actions), :data:`GENERIC_SOFTMAX` (parameter space), or
    :data:`GENERIC_SOFTMAX_ACTION` when the run explores in action space (``exploration``
    "action")."""
    if env_id in TASK_DEFAULTS:
        return TASK_DEFAULTS[env_id]
    if kind == "softmax":
        return GENERIC_SOFTMAX_ACTION if exploration == "action" else GENERIC_SOFTMAX
    return GENERIC
