"""Gymnasium ids of the wlps environments: ``wlps/LQG-v0`` and ``wlps/LQR-v0``.

Gymnasium >= 1.0 has no plugin entry points (it dropped them at 1.0), so an id becomes known
when something registers it. ``import wlps`` does not: it imports no gymnasium (it costs ~0.3 s,
numpy included, against ~20 ms for wlps) and changes no global state. Register the ids with an
explicit call, or import :mod:`wlps.envs` (the environment package registers them, as
gymnasium's own packages do), or let gymnasium import it through the id's module prefix::

    import wlps
    import gymnasium as gym
    wlps.register_envs()
    env = gym.make("wlps/LQG-v0")
    env = gym.make("wlps/LQR-v0", A=..., B=..., Q=..., R=..., noise_cov=...)

    env = gym.make("wlps.envs:wlps/LQG-v0")  # the same, with no call first

:func:`register_envs` is idempotent; the wlps commands that make environments call it.

Episodes: ``wlps/LQG-v0`` is the paper's task (:class:`~wlps.envs.lqg.LQGEnv`, c = 10), cut
by a ``TimeLimit`` into episodes of 200 steps (the paper's samples per iteration); a truncated
episode restarts at ``x_1 ~ N(0, 1)``. ``wlps/LQR-v0`` is :class:`~wlps.envs.lqr.LQREnv`
(default: the paper's task in matrix form with c = 0), also 200 steps. Pass
``max_episode_steps=`` to ``gym.make`` for another length, or build the env class directly for
one endless chain.
"""

from __future__ import annotations

__all__ = ["ENV_SPECS", "register_envs"]

#: id -> keyword arguments of ``gymnasium.register``.
ENV_SPECS = {
    "wlps/LQG-v0": {"entry_point": "wlps.envs.lqg:LQGEnv", "max_episode_steps": 200},
    "wlps/LQR-v0": {"entry_point": "wlps.envs.lqr:LQREnv", "max_episode_steps": 200},
}


def register_envs() -> list[str]:
    """Register the ids of :data:`ENV_SPECS` that gymnasium does not know yet; return them all."""
    from gymnasium.envs.registration import register, registry

    for env_id, spec in ENV_SPECS.items():
        if env_id not in registry:
            register(id=env_id, **spec)
    return list(ENV_SPECS)
