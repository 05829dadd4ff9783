"""The learner options of a run, each declared once (:class:`Option`): its default, constraint,
help, the learners and modes that read it. Validation, the refusal of an option a run would
not read, the CLI's ``--option`` help and the options table of the docs all derive from
:data:`OPTIONS`."""

from __future__ import annotations

from dataclasses import dataclass

from .._validation import Interval, OneOf, ParameterError, ParameterTypeError
from ..search.race import DEADLINE_RULES


class _FeatureSpec:
    """The constraint of an option naming one feature family and size, e.g. ``poly:3`` ("": none)."""

    def accepts(self, value) -> bool:
        if value in ("", "policy"):
            return True
        if not isinstance(value, str) or "," in value:
            return False
        try:
            _check_features(value)
        except ParameterError:
            return False
        return True

    def describe(self) -> str:
        return ("one family:size such as 'poly:3', 'policy' (each candidate's own features) or '' (the "
                "polynomial of value_order)")


_ALL = ("paper", "recommended")


_MODES = (("action", "paper"), ("action", "recommended"), ("parameter", "paper"), ("parameter", "recommended"))


_ACTION = (("action", "paper"), ("action", "recommended"))


_PARAM = (("parameter", "paper"), ("parameter", "recommended"))


@dataclass(frozen=True)
class Option:
    """One learner option of ``wlps run --option KEY=VALUE``: declared once, and read by the
    config's validation, the refusal of options a run would not read, the CLI's parsing (its
    type is the default's) and the options table of the docs (:func:`options_table`).

    Attributes
    ----------
    constraint : Interval, OneOf or a constraint object (``accepts``, ``describe``)
    default : the value a run takes when neither the user nor the task's entry gives one
    help : str  -- what it sets
    modes : tuple of (exploration, learner)  -- the runs that read it
    sets : str  -- what it belongs to, in the refusal's words ("the recommended learner", ...)
    criterion : tuple of str or None  -- the criteria that read it (None: all)
    requires : tuple (option, value) or None  -- another option's value it needs
    """

    constraint: object
    default: object
    help: str
    modes: tuple = _MODES
    sets: str = ""
    criterion: tuple | None = None
    requires: tuple | None = None

    def reason(self, cfg) -> str | None:
        """Why ``cfg``'s run would not read this option (with the fix), or None if it does."""
        mode = (cfg.exploration, cfg.learner)
        if mode not in self.modes:
            explorations = {e for e, _ in self.modes}
            if cfg.exploration not in explorations:
                (e,) = explorations
                return f"it sets {self.sets}; add --exploration {e}"
            learners = sorted(lrn for e, lrn in self.modes if e == cfg.exploration)
            return f"it sets {self.sets}; use --learner {' or '.join(learners)}"
        if self.criterion is not None and cfg.criterion not in self.criterion:
            return f"it sets {self.sets}; add --criterion {self.criterion[0]}"
        if self.requires is not None and _option(cfg, self.requires[0]) != self.requires[1]:
            return f"it sets {self.sets}; add --option {self.requires[0]}={self.requires[1]}"
        return None


_REC = "the recommended learner (the paper's refits by the weighted MLE alone)"


_REC_ACTION = (("action", "recommended"),)


#: Learner options: name -> :class:`Option`, the one declaration of each.
OPTIONS = {
    "weighting": Option(OneOf(("rank", "exp", "shift", "discounted")), "rank",
                        "weights that fit and score the candidates: RankReturns, ExponentialReturns, "
                        "ShiftedReturns or the paper's DiscountedReturns (c = 0, positive rewards only)",
                        modes=_ACTION + (("parameter", "paper"),),
                        sets="the weights of the paper's learner (a parameter-space recommended learner weighs "
                             "by the returns minus their mean)"),
    "ess_target": Option(Interval(0.0, 1.0, closed="right"), 0.5,
                         "with weighting 'exp': the ESS fraction the temperature is set to",
                         modes=_ACTION + (("parameter", "paper"),), sets="the temperature of weighting=exp",
                         requires=("weighting", "exp")),
    "select_every": Option(Interval(1, None, integer=True), 1, "choose the model every K iterations",
                           modes=_ACTION, sets="the IC's choice among the models of an action-space run"),
    "variance": Option(Interval(0.0, None, closed="neither"), 1.0, "Gaussian action variance (its start if learned)"),
    "variance_unit": Option(OneOf(("action", "range")), "action",
                            "the unit of variance and variance_floor: the env's action units, or s^2 with s half "
                            "the action range (the mean over its finite dimensions)"),
    "learn_variance": Option(OneOf((False, True)), False, "learn the Gaussian variance", modes=_ACTION,
                             sets="the action noise of an action-space run"),
    "kappa": Option(Interval(0.0, None, closed="neither"), 3.5, "recommended: proximal strength",
                    modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "lam": Option(Interval(0.0, 1.0), 0.9, "recommended: GAE parameter of the advantages", modes=_REC_ACTION,
                  sets=_REC + " of an action-space run"),
    "average_from": Option(Interval(0.0, 1.0), 0.1, "recommended: average the iterates from this fraction on",
                           modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "value_order": Option(Interval(0, 4, integer=True), 2, "recommended: degree of the value fit",
                          modes=_REC_ACTION, sets=_REC + " of an action-space run"),
    "horizon_terms": Option(OneOf((False, True)), True, "recommended: value features of the time to a truncation",
                            modes=_REC_ACTION, sets=_REC + " of an action-space run"),
    "kl": Option(Interval(0.0, None), 0.0,
                 "recommended: the mean KL of each step, a trust-region strength (0: the kappa rule)",
                 modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "value_features": Option(_FeatureSpec(), "",
                             "recommended: fit the value on this feature family (e.g. poly:3), or 'policy' for "
                             "each candidate's own features, not value_order",
                             modes=_REC_ACTION, sets=_REC + " of an action-space run"),
    "variance_floor": Option(Interval(0.0, None, closed="neither"), 1e-6, "lower bound of a learned Gaussian variance",
                             modes=_ACTION, sets="the action noise of an action-space run"),
    "kl_end": Option(Interval(0.0, None), 0.0,
                     "recommended, with kl: the KL target of the last iteration, geometric from kl (0: kl throughout)",
                     modes=(("action", "recommended"), ("parameter", "recommended")), sets=_REC),
    "param_variance": Option(Interval(0.0, None, closed="neither"), 0.01,
                             "exploration 'parameter': the search distribution's initial variance of every parameter",
                             modes=_PARAM, sets="the parameter-space search"),
    "param_variance_floor": Option(Interval(0.0, None, closed="neither"), 1e-4,
                                   "exploration 'parameter': lower bound of the search distribution's variances",
                                   modes=_PARAM, sets="the parameter-space search"),
    "param_mirrored": Option(OneOf((False, True)), False,
                             "exploration 'parameter': draw the controllers in antithetic pairs mu +- s eps "
                             "(n_envs even)", modes=_PARAM, sets="the parameter-space search"),
    "report": Option(OneOf(("last", "best")), "last",
                     "the policy evaluated and saved: the learner's report (its last or averaged iterate) or the "
                     "best iterate, whose batch had the highest mean episode return",
                     modes=_ACTION, sets="the iterate an action-space WLPS run reports"),
    "race_delta": Option(Interval(0.0, 1.0, closed="neither"), 0.05,
                         "criterion race: the chance of dropping the best candidate (its confidence bounds)",
                         modes=_MODES, sets="the race of the candidates", criterion=("race",)),
    "race_window": Option(Interval(1, None, integer=True), 2,
                          "criterion race: batches whose episodes score a candidate",
                          modes=_MODES, sets="the race of the candidates", criterion=("race",)),
    "race_min_batches": Option(Interval(1, None, integer=True), 2,
                               "criterion race: own batches of every candidate before the first comparison",
                               modes=_MODES, sets="the race of the candidates", criterion=("race",)),
    "race_deadline": Option(Interval(0.0, 1.0, closed="right"), 0.35,
                            "criterion race: share of the budget after which a survivor is kept (race_rule)",
                            modes=_MODES, sets="the race of the candidates", criterion=("race",)),
    "race_probe": Option(Interval(0, None, integer=True), 0,
                         "criterion race: episodes of each survivor's deterministic policy that score it at the "
                         "deadline (0: its training returns), counted in the samples",
                         modes=_MODES, sets="the race of the candidates", criterion=("race",)),
    "race_rule": Option(OneOf(DEADLINE_RULES), "one-se",
                        "criterion race: the survivor the deadline keeps: the highest mean, or the one-standard-"
                        "error rule (the fewest parameters within one SE of the highest mean)",
                        modes=_MODES, sets="the race of the candidates", criterion=("race",)),
}


def options_table() -> str:
    """The markdown table of :data:`OPTIONS` (the docs' options table is this text)."""
    names = {("action", "paper"): "action/paper", ("action", "recommended"): "action/recommended",
             ("parameter", "paper"): "parameter/paper", ("parameter", "recommended"): "parameter/recommended"}
    lines = ["| key | default | constraint | read by (exploration/learner) | meaning |", "|---|---|---|---|---|"]
    for k, o in OPTIONS.items():
        desc = o.constraint.describe() if hasattr(o.constraint, "describe") else str(o.constraint)
        read = "all" if o.modes == _MODES else ", ".join(names[m] for m in o.modes)
        if o.criterion:
            read += f"; criterion {'/'.join(o.criterion)}"
        if o.requires:
            read += f"; with {o.requires[0]}={o.requires[1]}"
        lines.append(f"| `{k}` | `{o.default!r}` | {desc} | {read} | {o.help} |")
    return "\n".join(lines)


def _option(cfg, name):
    return cfg.options.get(name, OPTIONS[name].default)


def _refuse_unused_options(cfg, given) -> None:
    """A ParameterError for an option the user gave that ``cfg``'s run never reads
    (:meth:`Option.reason`; a task's own defaults may carry options of its default mode, and are
    not checked). A baseline trains by its own rule: of the learner's options only ``report``
    and the race's, which no baseline reads, are refused there (the others are not checked)."""
    for key in given:
        if cfg.baseline is not None:
            why = ("it sets a WLPS run, and a baseline trains by its own rule; drop --baseline"
                   if key == "report" or key.startswith("race_") else None)
        else:
            why = OPTIONS[key].reason(cfg)
        if why:
            raise ParameterError(f"option {key}: unused here, since {why}.")


def _check_features(spec: str, d_x: int | None = None) -> int:
    """Parse ``spec`` as :func:`feature_families` would, and bound its sizes
    (:func:`~wlps.features.maps.family_sizes`), before anything is built; return its number of
    candidates. ``d_x`` None: the state dimension is not known yet."""
    from ..features.maps import family_sizes

    if not isinstance(spec, str):
        raise ParameterTypeError(f"features must be a spec string such as 'poly:1-3,rbf:10-50'; got {spec!r}.")
    try:
        return len(family_sizes(spec, d_x))
    except ParameterError as e:
        raise type(e)(f"features: {e} (spec {spec!r})") from None
