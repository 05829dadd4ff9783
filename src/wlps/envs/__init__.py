"""Environments: the paper's LQG (Gymnasium API, batched protocol) and its analytic truth."""

from . import lqg_truth
from .lqg import LQGEnv, LQGTask


def __getattr__(name):
    if name == "LQGSampler":  # lives in wlps.rollout, with the other samplers
        from ..rollout import LQGSampler

        return LQGSampler
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["LQGEnv", "LQGTask", "LQGSampler", "lqg_truth"]
