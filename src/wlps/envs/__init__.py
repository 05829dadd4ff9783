"""Environments: the paper's LQG and a multi-dimensional LQG (Gymnasium API) with their analytic truth.

Importing this package registers the Gymnasium ids ``wlps/LQG-v0`` and ``wlps/LQR-v0``
(:mod:`wlps.envs.registration`); ``gymnasium.make("wlps.envs:wlps/LQG-v0")`` does it too.
The multi-dimensional task and the space checks are imported on first use, so the figure
path, which needs only the 1-D LQG, does not pay for them.
"""

import importlib

from . import lqg_truth
from .lqg import LQGEnv, LQGTask
from .registration import register_envs

register_envs()

_LAZY = {
    "LQREnv": ".lqr", "LQRTask": ".lqr", "UnsupportedSpaceError": ".spaces",
    "LQGSampler": "..rollout",  # lives in wlps.rollout, with the other samplers
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    if name == "lqr_truth":
        return importlib.import_module(".lqr_truth", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["LQGEnv", "LQGTask", "LQREnv", "LQRTask", "LQGSampler", "UnsupportedSpaceError",
           "lqg_truth", "lqr_truth", "register_envs"]
