"""Environments: the paper's LQG (Gymnasium API, batched protocol) and its analytic truth."""

from . import lqg_truth
from .lqg import LQGEnv, LQGSampler, LQGTask

__all__ = ["LQGEnv", "LQGTask", "LQGSampler", "lqg_truth"]
