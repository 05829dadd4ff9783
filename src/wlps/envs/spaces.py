"""Which Gymnasium spaces the wlps samplers act in, and a typed one-line error for the others.

A wlps policy maps a real state vector to an action, so the samplers of :mod:`wlps.rollout`
need

- an observation space that is a real vector: ``Box`` (of any shape; it is flattened) or
  ``MultiBinary``. ``Discrete``, ``MultiDiscrete``, ``Dict`` and ``Tuple`` observations become
  one with ``gymnasium.wrappers.FlattenObservation`` (one-hot codes for the discrete parts).
  ``Text``, ``Graph``, ``Sequence`` and ``OneOf`` have no fixed-size flat form: they need an
  ``ObservationWrapper`` of your own that encodes them as a ``Box``;
- an action space the policy can draw from: ``Box`` for a Gaussian policy, ``Discrete`` for a
  softmax policy (:class:`~wlps.policies.softmax.SoftmaxPolicy`). Anything else needs an action wrapper to one of those two
  (``gymnasium.wrappers.TransformAction(env, func, action_space=Box(...))``).

The check runs before any sampling (before the first ``env.reset``), so a run fails at once
with the space and its fix named, not with an error from inside the environment. For a vector
environment the spaces of one sub-environment (``single_observation_space``,
``single_action_space``) are checked.
"""

from __future__ import annotations

from .._validation import ParameterError

__all__ = ["UnsupportedSpaceError", "env_spaces", "check_observation_space", "check_action_space",
           "discrete_start"]

_MAX_REPR = 80


class UnsupportedSpaceError(ParameterError):
    """An environment's observation or action space is one the wlps samplers cannot act in."""


def _name(space) -> str:
    text = repr(space)
    return text if len(text) <= _MAX_REPR else text[: _MAX_REPR - 3] + "..."


def env_spaces(env):
    """``(observation_space, action_space)`` of ``env``; of one sub-environment for a vector env.

    Either is None when the env does not declare it (a duck-typed env is not checked).
    """
    obs = getattr(env, "single_observation_space", None) or getattr(env, "observation_space", None)
    act = getattr(env, "single_action_space", None) or getattr(env, "action_space", None)
    return obs, act


def _flattenable(space, spaces) -> bool:
    """Whether FlattenObservation gives ``space`` a fixed-size real vector."""
    if isinstance(space, (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        return True
    if isinstance(space, spaces.Dict):
        return all(_flattenable(s, spaces) for s in space.spaces.values())
    if isinstance(space, spaces.Tuple):
        return all(_flattenable(s, spaces) for s in space.spaces)
    return False


def check_observation_space(space, where: str = "rollout") -> None:
    """Raise :class:`UnsupportedSpaceError` unless ``space`` is a real vector (Box, MultiBinary).

    Parameters
    ----------
    space : gymnasium.spaces.Space or None
        None (an env that declares no space) is not checked.
    where : str
        The caller, named in the message.
    """
    from gymnasium import spaces

    if space is None or isinstance(space, (spaces.Box, spaces.MultiBinary)):
        return
    if not isinstance(space, spaces.Space):
        return
    if _flattenable(space, spaces):
        why = ("a category index is not a real vector" if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete))
               else "wlps policies act on one real vector")
        onehot = any(not isinstance(s, spaces.Box) for s in _leaves(space, spaces))
        fix = ("wrap the env: gymnasium.wrappers.FlattenObservation(env) gives a Box"
               + (" (one-hot codes of the discrete parts)." if onehot else "."))
    else:
        text = any(isinstance(s, spaces.Text) for s in _leaves(space, spaces))
        why = ("text is not a real vector; FlattenObservation would give character indices" if text
               else "it has no fixed-size real-vector form")
        fix = ("wrap the env in a gymnasium.ObservationWrapper of your own whose observation_space "
               "is a Box of features.")
    raise UnsupportedSpaceError(
        f"{where}: the observation space {_name(space)} is not supported ({why}). Fix: {fix}"
    )


def _leaves(space, spaces):
    if isinstance(space, spaces.Dict):
        for s in space.spaces.values():
            yield from _leaves(s, spaces)
    elif isinstance(space, spaces.Tuple):
        for s in space.spaces:
            yield from _leaves(s, spaces)
    else:
        yield space


def check_action_space(space, *, gaussian: bool | None, where: str = "rollout") -> None:
    """Raise :class:`UnsupportedSpaceError` unless the policy can act in the action ``space``.

    Parameters
    ----------
    space : gymnasium.spaces.Space or None
        None (an env that declares no space) is not checked.
    gaussian : bool or None
        True for a Gaussian policy (real actions: needs a Box), False for a policy of
        discrete actions (needs a Discrete), None when the policy's kind is unknown (then Box
        and Discrete are both accepted).
    where : str
        The caller, named in the message.
    """
    from gymnasium import spaces

    if space is None or not isinstance(space, spaces.Space):
        return
    if isinstance(space, spaces.Box):
        if gaussian is False:
            raise UnsupportedSpaceError(
                f"{where}: the action space {_name(space)} takes real actions, which a policy of "
                "discrete actions does not draw. Fix: use a Gaussian policy "
                "(wlps.LinearGaussianPolicy), or gymnasium.wrappers.DiscretizeAction(env, bins)."
            )
        return
    if isinstance(space, spaces.Discrete):
        if gaussian:
            raise UnsupportedSpaceError(
                f"{where}: the action space {_name(space)} takes one of {int(space.n)} integer "
                "actions, which a Gaussian policy does not draw. Fix: use a softmax policy, "
                f"wlps.policies.SoftmaxPolicy(features, n_actions={int(space.n)}), instead of "
                "LinearGaussianPolicy."
            )
        return
    kind = type(space).__name__
    raise UnsupportedSpaceError(
        f"{where}: the action space {_name(space)} is not supported (wlps policies draw a Box or "
        f"a Discrete action). Fix: wrap the env so it takes one, e.g. "
        f"gymnasium.wrappers.TransformAction(env, func, action_space=Box(...)) with func mapping "
        f"a Box action to a {kind} action."
    )


def discrete_start(space) -> int:
    """The first action of a ``Discrete(n, start)`` space (0 for any other space): a softmax
    policy draws an index ``a`` in ``[0, n)`` and the env is sent ``start + a``."""
    from gymnasium import spaces

    return int(space.start) if isinstance(space, spaces.Discrete) else 0
