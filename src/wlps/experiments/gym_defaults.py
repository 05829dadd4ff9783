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
    exploration : {"action", "parameter"}
        Where the search explores: the paper's action noise, or a search distribution over the
        controller's parameters (:class:`wlps.search.parameter.ParameterWLPS`, our variant).
    iterations, samples : int
        Iterations and env steps per iteration.
    n_envs : int
        Sub-environments of the vector env the samples are drawn from (the tuning runs' value:
        it changes the sample stream and the segment lengths, so the results depend on it).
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
    exploration: str = "action"
    iterations: int = 25
    samples: int = 2000
    n_envs: int = 1
    criterion: str = "ic"
    beta: float = 0.99
    options: dict = field(default_factory=dict)
    tuning_seeds: tuple = ()
    note: str = ""


#: A task without an entry: a linear policy first, the paper's learner on rank weights.
GENERIC = TaskDefaults(note="no per-task entry: the generic defaults, tuned on nothing")

#: What the Gaussian tasks' recommended learner shares: a learned diagonal variance (floored),
#: GAE 0.95, the last iterate (no averaging); each entry adds its variance, floor and KL target.
_KL_GAUSSIAN = {"learn_variance": True, "variance_floor": 1e-3, "lam": 0.95, "average_from": 1.0}

#: Gymnasium id -> :class:`TaskDefaults`.
TASK_DEFAULTS: dict = {
    # ---------------------------------------------------------------- discrete actions
    "CartPole-v1": TaskDefaults(
        policy="softmax", features="poly:1-2,rbf:16-32,fourier:16-32", learner="paper",
        iterations=24, samples=2000, beta=0.99,
        options={"weighting": "exp", "ess_target": 0.35, "select_every": 3},
        tuning_seeds=tuple(range(100, 183)) + tuple(range(190, 195)),
        note="grid weighting rank|exp x (24x2000, 48x1000, 16x3000) x beta .99|.95 on poly:1 alone, "
             "30 evaluation episodes, seeds 100-112: exp at 24 x 2000 the only cell >= 475 on all 13 "
             "(rank: 4 of 13 below 320); then ESS target 0.5 | 0.25 with these candidates on seeds "
             "113-132: 1 | 6 of 20 below 475 (at 0.25 the IC picks richer models); then on seeds "
             "133-157 (a cell stopped early at 2-3 misses): ESS .5 2 of 25 below 475, beta "
             ".995 3 of 13, ESS .35 1 of 25 (470.4, 5 poly:2 picks), ESS .35 select_every 3 0 of 25, "
             "poly:1 alone at ESS .25 0 of 25, the recommended learner with a kl target (.01 | .03 | .1: "
             "1 | 0 | 0 of seeds 190-194) kl .03 5 of 22 | kl .05 beta .995 3 of 3; rule: no miss, "
             "keeping model selection: ESS .35 select_every 3, 0 of 25 below 475 on 158-182 too "
             "(poly:1 alone at .25 also 0 of 25 there); 24 x 2000 keeps every counted step under 50 000"),
    # ---------------------------------------------------------------- continuous actions
    "MountainCarContinuous-v0": TaskDefaults(
        policy="gaussian", features="poly:1-2,rbf:16-32", learner="paper",
        iterations=25, samples=3996, beta=0.99, options={"weighting": "exp", "variance": 2.0},
        tuning_seeds=(100, 101, 102, 103, 104),
        note="25 x 3996 = 99 900 env steps (4 episodes of 999 per iteration); on tuning seeds "
             "100-102 (20 evaluation episodes) recommended (var 1) 61.8/56.1/-260.9, paper+rank "
             "93.0/-0.0/98.0, paper+exp 95.1/92.9/-0.9; on 100-104 paper+exp with variance 2 "
             "reached the goal in all 5 (min 87.2) against 4 of 5 with variance 1: the largest minimum "
             "(tuned with the zero-policy first batch at variance 0.5 and an unclipped evaluation, "
             "both fixed since; see docs/gymnasium.md)"),
    # Gaussian policies with a learned diagonal variance, stepped by ProximalWLPS with a KL
    # target (docs/gymnasium.md, "Continuous actions"); measured with --n-envs 4 (Swimmer 8)
    "InvertedPendulum-v5": TaskDefaults(
        policy="gaussian", features="poly:1", learner="recommended",
        iterations=50, samples=2000, n_envs=4, beta=0.995,
        options={**_KL_GAUSSIAN, "variance": 0.5, "variance_floor": 0.05, "kl": 0.01},
        tuning_seeds=(100, 101, 102, 103, 104),
        note="kl 0.01 | 0.05 at beta 0.99 on seed 100 (1000 | 227, 20 evaluation episodes); beta "
             "0.99 | 0.995 | 0.999 on 103-104 (0.99 drifted off at 430, the others 1000); then "
             "variance floor 1e-3 | 0.05 x kl 0.01 | 0.02 on 100-104, 30 episodes: 4 of 5 at 1000 "
             "in each cell, the other 143 | 303 (kl .01) and 86 (kl .02, floor .05): the highest "
             "lowest, floor 0.05 with kl 0.01"),
    "Pendulum-v1": TaskDefaults(
        policy="gaussian", features="poly:3", learner="recommended",
        iterations=50, samples=4000, n_envs=4, beta=0.99,
        options={**_KL_GAUSSIAN, "variance": 1.0, "kl": 0.02, "kl_end": 0.005,
                 "value_features": "poly:3"},
        tuning_seeds=tuple(range(100, 125)),
        note="on seed 100 (20 episodes) rbf:16-64 / fourier:32-64 with kl .02-.05, beta .9-.99, "
             "variance fixed or learned: -400 to -880; poly:3 -657 at 100 x 2000 (unstable after "
             "-150); 50 x 4000 on 101-104 (30 episodes): -146/-135/-192/-279; the IC over "
             "poly:1-3,rbf:32 kept poly:1 (poly:2-3 were rank deficient on cos^2 + sin^2 = 1, then "
             "scored with an over-counted m; now reduced, and the IC still keeps poly:1: "
             "docs/gymnasium.md): -940/-844 on 102-103; then (16-column poly:3, 100 "
             "episodes) on 105-112 the last iterate at constant kl .02 | average_from .5 | .8 | .9 | "
             "kl_end .002 | .005: lowest -261.3 | -281.1 | -407.9 | -381.3 (seed 105 each, the only "
             "miss) | -178.4 | -175.2; kl_end .002 | .005 on 113-124: lowest -208.2 (115) | -172.3: "
             "kl_end .005, the highest lowest, >= -200 on all 20"),
    "Swimmer-v5": TaskDefaults(
        policy="gaussian", features="poly:1", learner="recommended", exploration="parameter",
        iterations=50, samples=20000, n_envs=20, beta=0.9999,
        options={"variance": 0.3, "param_variance": 0.04, "kl": 0.4, "average_from": 0.9,
                 "param_mirrored": True},
        tuning_seeds=tuple(range(100, 175)),
        note="parameter-space WLPS (ours), 50 x 20 episodes of 1000 steps, 100 evaluation episodes, "
             "seeds 115-118: kl .2 with a zero-action first batch 308.4/320.0/317.7/315.7; then the "
             "first batch at variance .3: kl .2 279.7/341.2/349.5/343.9 | kl .4 273.2/348.2/354.2/349.4 "
             "| kl .2 first batch at variance .01 349.6/346.7/351.1/356.8 | kl .4 param_variance .04 "
             "355.4/353.7/356.7/354.2 | 25 x 40 episodes kl .4 231.9/344.5/348.0/338.3: the highest "
             "lowest, kl .4 with param_variance .04, then confirmed on fresh seeds 119-146 (345.9-357.4, "
             "28 of 28 above 325; a script of the method on seed 114 first: kl .05 | .1 | "
             ".2 296.6 | 343.2 | 349.7, 20 episodes). Then, by a rule fixed before the runs (adopt if "
             "the lowest is no more than 5 below and the mean training return at 500 000 steps "
             "higher), independent | mirrored draws on fresh seeds 147-154: lowest 47.3 (seed 152) "
             "| 350.5, mean 317.1 | 354.8, training at 500 000 steps 228.7 | 265.2: param_mirrored, "
             "confirmed on fresh seeds 155-174 (344.3-357.7, 20 of 20 above 325). Action-space "
             "exploration, tuned on 100-113 (the former default, mean 23.4 on the evaluation "
             "seeds: docs/gymnasium.md): --exploration action --iterations 125 --samples 8000 --n-envs 8 --option learn_variance=true "
             "--option variance_floor=0.2 --option kl=0.05 --option lam=0.95 --option average_from=1"),
}


def defaults_for(env_id: str) -> TaskDefaults:
    """The entry of ``env_id``, or :data:`GENERIC`."""
    return TASK_DEFAULTS.get(env_id, GENERIC)
