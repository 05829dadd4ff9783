"""Training on any Gymnasium task, the layer under :class:`wlps.Agent` and ``wlps run`` /
``wlps eval``, split by concern (data flows down the list):

- :mod:`~wlps.training.defaults`: the settings a task trains with when none is given;
- :mod:`~wlps.training.options`: the learner options, each declared once;
- :mod:`~wlps.training.config`: the settings of one run (:class:`GymRunConfig`);
- :mod:`~wlps.training.task`: the env (``module:Id`` ids, missing extras, spaces, size bounds);
- :mod:`~wlps.training.learners`: the candidate models, the weighting, the learner;
- :mod:`~wlps.training.evaluation`: seeded evaluation episodes;
- :mod:`~wlps.training.trainer`: a run on the one driver loop (:func:`train`,
  :class:`TrainingRun`, baselines, parameter space);
- :mod:`~wlps.training.policy_files`: policy.json, read without running code;
- :mod:`~wlps.training.sweeps`: run records, sweeps over seeds and their summary.
"""

from .config import GymRunConfig
from .evaluation import Evaluation, evaluate, random_evaluation, time_limit
from .learners import candidate_models
from .options import OPTIONS, Option, options_table
from .policy_files import (load_policy, policy_from_dict, policy_to_dict, read_policy_file, register_feature_map,
                           save_policy)
from .sweeps import (SweepConfig, gym_trials, method_label, parse_seeds, result_from_arrays, run_record, run_sweep,
                     seed_statistics, summary_table, write_run)
from .task import check_eval_episodes, check_task, episode_length, make_env, registered_id
from .trainer import GymRunResult, TrainingRun, train, train_baseline, train_parameter

__all__ = ["GymRunConfig", "GymRunResult", "Evaluation", "SweepConfig", "OPTIONS", "Option", "options_table",
           "train", "TrainingRun", "train_baseline", "train_parameter", "registered_id", "make_env",
           "check_task", "check_eval_episodes", "episode_length", "register_feature_map", "evaluate", "random_evaluation", "time_limit",
           "candidate_models", "policy_to_dict", "policy_from_dict", "save_policy", "load_policy",
           "read_policy_file", "run_record", "write_run", "gym_trials", "result_from_arrays", "run_sweep",
           "summary_table", "seed_statistics", "parse_seeds", "method_label"]
