"""The five checks together: :class:`VerifyConfig`, :func:`run_verify` and :class:`VerifyResult`."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields

from ..._validation import ParameterError, ParameterTypeError, check_kwargs
from . import lemma2_rate, lemma3_coverage, monotone_improvement, theorem1_emps, theorem2_laplace
from .shared import VERDICTS, Setting, frozen_map

__all__ = ["CHECKS", "VerifyConfig", "VerifyResult", "run_verify"]

#: Name -> module of every check, in the order they run; each module has ``run(setting, config)``.
CHECKS = {
    "lemma2_rate": lemma2_rate,
    "lemma3_coverage": lemma3_coverage,
    "theorem1_emps": theorem1_emps,
    "theorem2_laplace": theorem2_laplace,
    "monotone_improvement": monotone_improvement,
}

#: Name -> config class of each part of a :class:`VerifyConfig`.
_PARTS = {
    "setting": Setting,
    "lemma2_rate": lemma2_rate.Lemma2Config,
    "lemma3_coverage": lemma3_coverage.Lemma3Config,
    "theorem1_emps": theorem1_emps.Theorem1Config,
    "theorem2_laplace": theorem2_laplace.Theorem2Config,
    "monotone_improvement": monotone_improvement.MonotoneConfig,
}
#: Flat key (as in verify.json) -> the part that owns it; the keys of two parts never collide.
_OWNER = {f.name: part for part, cls in _PARTS.items() for f in fields(cls)}

#: Overrides of :meth:`VerifyConfig.quick`: a few seconds; the checks keep their meaning. The lag
#: task of ``lemma3_coverage`` keeps its full size: with fewer sequences HC0 and the sandwich are
#: within each other's tolerance, and the mutations of the lag terms (run on the quick checks)
#: would pass.
QUICK = {
    "rate_ns": (100, 300, 1000, 3000), "rate_replications": 400, "rate_far_replications": 400,
    "coverage_n": 1000, "coverage_extra_ns": (), "coverage_replications": 1000,
    "emps_betas": (0.9, 0.95, 0.99), "emps_n": 2000, "emps_sequences": 500, "emps_truth_n": 100000,
    "laplace_ns": (100, 1000, 10000), "laplace_replications": 40, "laplace_grid": 81,
    "monotone_ns": (5000, 20000), "monotone_trials": 100, "monotone_iterations": 20,
    "monotone_kernel_trials": 100,
}


@dataclass(frozen=True)
class VerifyConfig:
    """Everything a ``wlps verify`` run depends on: the shared :class:`Setting` and one config per
    check. ``to_dict()`` is the flat dict recorded in ``verify.json`` (keys such as ``seed``,
    ``rate_ns``, ``coverage_replications``); :meth:`from_dict` reads it back.

    Parameters
    ----------
    setting : Setting
    lemma2_rate : Lemma2Config
    lemma3_coverage : Lemma3Config
    theorem1_emps : Theorem1Config
    theorem2_laplace : Theorem2Config
    monotone_improvement : MonotoneConfig
    """

    setting: Setting = field(default_factory=Setting)
    lemma2_rate: lemma2_rate.Lemma2Config = field(default_factory=lemma2_rate.Lemma2Config)
    lemma3_coverage: lemma3_coverage.Lemma3Config = field(default_factory=lemma3_coverage.Lemma3Config)
    theorem1_emps: theorem1_emps.Theorem1Config = field(default_factory=theorem1_emps.Theorem1Config)
    theorem2_laplace: theorem2_laplace.Theorem2Config = field(default_factory=theorem2_laplace.Theorem2Config)
    monotone_improvement: monotone_improvement.MonotoneConfig = field(
        default_factory=monotone_improvement.MonotoneConfig)

    def __post_init__(self):
        for part, cls in _PARTS.items():
            value = getattr(self, part)
            if not isinstance(value, cls):
                raise ParameterTypeError(f"{part} must be a {cls.__name__}; got {type(value).__name__}.")

    @classmethod
    def from_dict(cls, values: Mapping) -> VerifyConfig:
        """A config from flat keys (those of ``to_dict``; missing ones keep their defaults).

        Raises
        ------
        ParameterTypeError
            An unknown key (with the closest known one).
        ParameterError
            A value outside its domain, naming the key.
        """
        check_kwargs("VerifyConfig", values, _OWNER)
        by_part = {part: {} for part in _PARTS}
        for key, value in values.items():
            by_part[_OWNER[key]][key] = value
        return cls(**{part: _PARTS[part](**kw) for part, kw in by_part.items()})

    @classmethod
    def default(cls, seed: int = 0, **overrides) -> VerifyConfig:
        """The full-size configuration of ``wlps verify`` (about a minute)."""
        return cls.from_dict({"seed": seed, **overrides})

    @classmethod
    def quick(cls, seed: int = 0, **overrides) -> VerifyConfig:
        """A small configuration for tests and ``--quick`` (a few seconds); the checks keep their meaning."""
        return cls.from_dict({"seed": seed, **QUICK, **overrides})

    def replace(self, **changes) -> VerifyConfig:
        """A copy with some flat keys changed, e.g. ``config.replace(seed=1)``."""
        return VerifyConfig.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict:
        out = {}
        for part in _PARTS:
            out.update(asdict(getattr(self, part)))
        return out


@dataclass(frozen=True)
class VerifyResult:
    """What :func:`run_verify` returns: the config, each check's result object, the two kinds of
    outcome and the timings. ``to_dict()`` is the content of ``verify.json``.

    ``passed`` is about the library: every check found that it computes its part correctly.
    ``verdicts`` is about the paper: claim name -> "holds", "holds in part" or "refuted" (each
    check's ``claims`` give the statement, the figure, its SE and the condition).
    """

    config: VerifyConfig
    checks: Mapping  #: check name -> its result object (``passed``, ``claims``, figures)
    passed: bool  #: every check passed (the library computes what the checks test correctly)
    wall_s: float
    by_check_s: Mapping  #: check name -> seconds

    @property
    def verdicts(self) -> Mapping:
        """Claim name -> verdict, over every check's ``claims``, in order."""
        return frozen_map((c.claim, c.verdict) for res in self.checks.values() for c in res.claims)

    @property
    def verdict_counts(self) -> Mapping:
        """Verdict -> number of claims that carry it (every verdict listed, zeros included)."""
        v = list(self.verdicts.values())
        return frozen_map((k, v.count(k)) for k in VERDICTS)

    def to_dict(self) -> dict:
        return {
            "config": self.config.to_dict(),
            "checks": {name: res.to_dict() for name, res in self.checks.items()},
            "passed": self.passed,
            "verdicts": dict(self.verdicts),
            "verdict_counts": dict(self.verdict_counts),
            "timings": {"wall_s": self.wall_s, "by_check_s": dict(self.by_check_s)},
        }


def run_verify(config: VerifyConfig, progress=None) -> VerifyResult:
    """Run the five checks of ``config``; no file is written.

    ``progress``, if given, is called with 1 after each check (e.g. a tqdm bar's ``update``).
    """
    if not isinstance(config, VerifyConfig):
        raise ParameterError(f"config must be a VerifyConfig; got {type(config).__name__}.")
    checks, timings = {}, {}
    t_all = time.perf_counter()
    for name, module in CHECKS.items():
        t0 = time.perf_counter()
        checks[name] = module.run(config.setting, getattr(config, name))
        timings[name] = time.perf_counter() - t0
        if progress is not None:
            progress(1)
    return VerifyResult(
        config=config,
        checks=frozen_map(checks),
        passed=all(r.passed for r in checks.values()),
        wall_s=time.perf_counter() - t_all,
        by_check_s=frozen_map(timings),
    )
