"""Policy files (``policy.json``, format ``wlps.policy/1``): the model, its parameters, the env id
and the config, as plain JSON. Loading builds only the classes it knows (the built-in feature
maps and those a user registered, :func:`register_feature_map`) and never runs code from the
file; every parameter is checked finite."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .._validation import ParameterError, ParameterTypeError

_POLICY_FORMAT = "wlps.policy/1"


#: Feature maps a user registered (:func:`register_feature_map`), by class name.
_REGISTERED_MAPS: dict = {}


def register_feature_map(cls):
    """Let policy files hold ``cls``, a user-defined feature map, by its class name.

    ``cls`` must be a frozen dataclass subclass of :class:`~wlps.features.maps.FeatureMap`
    whose fields are JSON values (numbers, strings, booleans, None, nested lists; a file's
    lists come back as tuples, so convert them in ``__post_init__`` if the map needs arrays)
    or other saveable maps. A saved policy names the class; loading it calls ``cls(**fields)``
    on the class registered under that name in the loading process, so the user's module
    must be imported (and register the class) before the load: the file itself never names
    code to import or run. Returns ``cls``, so it can decorate the class definition.
    Registering the same class again does nothing; another class of a taken name is refused.
    """
    from ..features.maps import FeatureMap

    if not (isinstance(cls, type) and issubclass(cls, FeatureMap) and dataclasses.is_dataclass(cls)):
        raise ParameterTypeError(f"register_feature_map needs a dataclass subclass of wlps.FeatureMap; got "
                                 f"{cls!r}. Decorate the map with @dataclasses.dataclass(frozen=True).")
    taken = _classes().get(cls.__name__)
    if taken is not None and taken is not cls:
        raise ParameterError(f"register_feature_map: the name {cls.__name__!r} is taken by "
                             f"{taken.__module__}.{taken.__qualname__}; rename the class.")
    _REGISTERED_MAPS[cls.__name__] = cls
    return cls


def _classes():
    from ..features import maps
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    return {**_REGISTERED_MAPS,
            **{c.__name__: c for c in (LinearGaussianPolicy, SoftmaxPolicy, maps.Identity, maps.Polynomial,
                                       maps.TotalDegreePolynomial, maps.RBF, maps.Fourier, maps.Standardized,
                                       maps.Columns)}}


def _encode(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if _classes().get(type(obj).__name__) is not type(obj):
            raise ParameterTypeError(f"cannot save a {type(obj).__name__}; policy.json holds the wlps "
                                     f"policies and feature maps {sorted(_classes())}, and the maps "
                                     f"registered with wlps.register_feature_map(cls).")
        return {"type": type(obj).__name__,
                **{f.name: _encode(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, (tuple, list, np.ndarray)):
        return [_encode(v) for v in obj]
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    return obj


#: What a policy.json may be: its size on disk and the depth of its model specification (a
#: policy of wlps run is a few kB to a few MB, nested at most ~6 deep); checked before parsing.
MAX_POLICY_BYTES = 64 * 2**20


MAX_POLICY_DEPTH = 32


def _decode(obj, depth: int = 0):
    if depth > MAX_POLICY_DEPTH:
        raise ParameterError(f"policy: the model specification is nested more than {MAX_POLICY_DEPTH} "
                             f"deep, deeper than any wlps policy; pass the policy.json that wlps run wrote.")
    if isinstance(obj, dict):
        classes = _classes()
        kind = obj.get("type")
        if not isinstance(kind, str) or kind not in classes:
            raise ParameterError(f"policy: unknown type {kind!r} in the model specification; expected one "
                                 f"of {sorted(classes)} (a file of another wlps version, or a user's map: import its "
                                 f"module, which calls wlps.register_feature_map, before loading).")
        fields = {k: _decode(v, depth + 1) for k, v in obj.items() if k != "type"}
        try:
            return classes[kind](**fields)
        except ParameterError as e:
            raise type(e)(f"policy: {kind}: {e}") from None
        except (TypeError, ValueError) as e:  # an unknown or missing field, a value of the wrong kind
            raise ParameterError(f"policy: the {kind} in the model specification is malformed "
                                 f"({' '.join(str(e).split())}).") from None
    if isinstance(obj, list):
        return tuple(_decode(v, depth + 1) for v in obj)
    return obj


def _finite_params(raw, model) -> np.ndarray:
    """The ``params`` of a policy file as a finite float vector of the model's size, or a
    one-line ParameterError (a string, ragged lists, null, NaN, inf, booleans)."""
    if not isinstance(raw, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                            for v in raw):
        got = type(raw).__name__ if not isinstance(raw, list) else next(
            type(v).__name__ if v is not None else "null" for v in raw
            if not isinstance(v, (int, float)) or isinstance(v, bool))
        raise ParameterError(f"policy: params must be a flat list of numbers; got {got} "
                             f"(pass the policy.json that wlps run wrote).")
    try:
        p = np.array(raw, dtype=float)
    except OverflowError:  # an integer beyond float
        p = np.array([math.inf])
    if not np.isfinite(p).all():
        bad = np.flatnonzero(~np.isfinite(p))
        raise ParameterError(f"policy: params must be finite; {bad.size} of {p.size} are nan or inf "
                             f"(first at index {bad[0]}), so the policy would act on no number.")
    if p.size != model.n_params:
        raise ParameterError(f"policy: params has {p.size} values but the model takes {model.n_params}; "
                             f"the file is edited or truncated.")
    return p


def policy_to_dict(model, params, **extra) -> dict:
    """The model specification and parameters as JSON data (what policy.json holds)."""
    return {"format": _POLICY_FORMAT, "model": _encode(model),
            "params": [float(v) for v in np.asarray(params, dtype=float)], **extra}


def policy_from_dict(data: dict):
    """The bound policy of :func:`policy_to_dict` data (the model rebuilt from its specification)."""
    if not isinstance(data, dict) or data.get("format") != _POLICY_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ParameterError(f"policy: not a wlps policy file (format {got!r}, expected "
                             f"{_POLICY_FORMAT!r}); pass the policy.json that wlps run wrote.")
    for key in ("model", "params"):
        if key not in data:
            raise ParameterError(f"policy: the file has no {key!r}; pass the policy.json that wlps run wrote.")
    if not isinstance(data["model"], dict):
        raise ParameterError(f"policy: model must be an object with a 'type' (the policy class); got a "
                             f"{type(data['model']).__name__}.")
    model = _decode(data["model"])
    if not hasattr(model, "bind") or not hasattr(model, "n_params"):
        raise ParameterError(f"policy: model is a {type(model).__name__}, not a policy (LinearGaussianPolicy "
                             f"or SoftmaxPolicy).")
    try:
        return model.bind(_finite_params(data["params"], model))
    except (KeyError, TypeError) as e:
        raise ParameterError(f"policy: the model specification is incomplete or malformed ({e}).") from None


def save_policy(path, model, params, **extra) -> Path:
    """Write policy.json (atomically): enough to rebuild the policy without the run."""
    from ..store import write_json

    return write_json(Path(path), policy_to_dict(model, params, **extra))


def load_policy(path):
    """The policy saved by :func:`save_policy` / ``wlps run``, as a bound model that acts."""
    return policy_from_dict(read_policy_file(path))


def read_policy_file(path):
    """The JSON data of a policy file (policy.json, or an Agent save), checked before and while
    it is parsed: its size, UTF-8, no NaN/Infinity constants, its nesting; a one-line
    ParameterError for each."""
    import json

    size = Path(path).stat().st_size
    if size > MAX_POLICY_BYTES:
        raise ParameterError(f"policy: {path} holds {size:,} bytes, more than the limit of "
                             f"{MAX_POLICY_BYTES // 2**20} MiB for a policy file (a wlps policy is a few kB "
                             f"to a few MB); pass the policy.json that wlps run wrote.")

    def no_constant(name):  # NaN, Infinity: not JSON, and no policy of wlps run holds them
        raise ValueError(f"{name} is not a JSON number")

    try:
        with open(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"), parse_constant=no_constant)
    except json.JSONDecodeError as e:
        raise ParameterError(f"policy: {path} is not JSON ({e.msg} at line {e.lineno}).") from None
    except UnicodeDecodeError as e:
        raise ParameterError(f"policy: {path} is not UTF-8 text (byte {e.start}); pass the policy.json "
                             f"that wlps run wrote.") from None
    except RecursionError:
        raise ParameterError(f"policy: {path} is nested deeper than any wlps policy (more than "
                             f"{MAX_POLICY_DEPTH} levels); pass the policy.json that wlps run wrote.") from None
    except ValueError as e:
        raise ParameterError(f"policy: {path}: {e}; pass the policy.json that wlps run wrote.") from None
    return data
