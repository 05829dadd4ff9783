"""Environments: the paper's LQG and a multi-dimensional LQG (Gymnasium API) with their analytic truth.

Importing this package registers the Gymnasium ids ``wlps/LQG-v0`` and ``wlps/LQR-v0``
(:mod:`wlps.envs.registration`); ``gymnasium.make("wlps.envs:wlps/LQG-v0")`` does it too.
"""

from . import lqg_truth, lqr_truth
from .lqg import LQGEnv, LQGTask
from .lqr import LQREnv, LQRTask
from .registration import register_envs
from .spaces import UnsupportedSpaceError

register_envs()


def __getattr__(name):
    if name == "LQGSampler":  # lives in wlps.rollout, with the other samplers
        from ..rollout import LQGSampler

        return LQGSampler
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["LQGEnv", "LQGTask", "LQREnv", "LQRTask", "LQGSampler", "UnsupportedSpaceError",
           "lqg_truth", "lqr_truth", "register_envs"]
