"""The report of a ``wlps verify`` run, drawn from its saved data (``verify.json``).

``data`` is the dict of :meth:`wlps.experiments.verify.VerifyResult.to_dict`, or the same read
back from ``verify.json``. :func:`verify_markdown` gives the text of ``verify.md`` (the verdict
table, one row per claim of the paper; the check table, whether the library computes each part
correctly; then the figures of each check), :func:`verdict_lines` the lines ``wlps verify``
prints, and :func:`verify_figures` the five plots, by file name. Nothing here computes a check
or writes a file: ``wlps verify`` saves them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["check_headline", "claims_of", "summary_line", "verdict_lines", "verify_figures", "verify_markdown"]

#: Resolution of the figures (``savefig`` uses the figure's own).
DPI = 110


def _f(x, digits=4):
    if x is None:
        return "n/a"
    if isinstance(x, (list, tuple)):
        return "(" + ", ".join(_f(v, digits) for v in x) + ")"
    x = float(x)
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def claims_of(data: dict) -> list[tuple[str, dict]]:
    """``(check name, claim dict)`` of every claim, in the order of the checks."""
    return [(name, c) for name, chk in data["checks"].items() for c in chk.get("claims", ())]


def _value(c: dict) -> str:
    se = c["se"]
    if se is None or (isinstance(se, float) and math.isnan(se)):
        return f"{_f(c['value'])} (closed form)"
    return f"{_f(c['value'])} +- {_f(se, 2)}"


def _cell(text: str) -> str:
    """Text for a markdown table cell: a literal ``|`` (as in ``|g*|``) would end the cell."""
    return str(text).replace("|", "\\|")


def summary_line(data: dict) -> str:
    """Both counts: checks whose library part is correct, and the claims by verdict."""
    checks = data["checks"]
    n_ok = sum(bool(c["passed"]) for c in checks.values())
    counts = data.get("verdict_counts") or {}
    total = sum(counts.values())
    parts = ", ".join(f"{k} {counts.get(k, 0)}" for k in ("holds", "holds in part", "refuted"))
    return (f"library correct in {n_ok}/{len(checks)} checks; paper's claims ({total}): {parts}")


def verdict_lines(data: dict) -> list[str]:
    """What ``wlps verify`` prints: per check whether the library is correct, then one verdict
    per claim with its figure, standard error and condition."""
    lines = []
    for name, chk in data["checks"].items():
        lines.append(f"  library {'OK  ' if chk['passed'] else 'FAIL'}  {name}")
    w = max((len(c["claim"]) for _, c in claims_of(data)), default=10)
    for _, c in claims_of(data):
        lines.append(f"  {c['verdict'].upper():<14s} {c['claim']:<{w}s}  {c['section']}: {c['figure']} = {_value(c)} "
                     f"(target {c['target']})")
        lines.append(f"  {'':<14s} {'':<{w}s}  {c['condition']}")
    return lines


#: The flags in each check's data that decide its ``passed`` (``*`` for every element of a list);
#: the figures behind the other parts are in :func:`check_headline`'s text.
DECIDING = {
    "lemma2_rate": ("far.on_theta_bar", "far.off_theta_prime"),
    "lemma3_coverage": ("by_n.0.by_cov_type.sandwich.coverage_ok", "lag.by_cov_type.sandwich.coverage_ok", "lag.sd_ok"),
    "theorem1_emps": ("by_beta.*.wlps_sample_vs_truth_ok",),
    "theorem2_laplace": ("quadrature_ok", "predictions_ok", "bounded_ok", "llf_growth_ok", "returns_ok",
                         "learned_variance.laplace_ok", "learned_variance.ic_ok"),
    "monotone_improvement": ("by_n.*.first_step_ok", "kernel.step_ok", "kernel.ic_ok"),
}


def _flags(node, path: list[str], prefix: str = ""):
    """``(name, value)`` of the flags at ``path`` below ``node``; missing parts are skipped."""
    if not path:
        yield prefix.rstrip("."), node
        return
    head, rest = path[0], path[1:]
    if isinstance(node, list):
        idx = range(len(node)) if head == "*" else [int(head)] if head.isdigit() and int(head) < len(node) else []
        for i in idx:
            yield from _flags(node[i], rest, f"{prefix}{i}.")
    elif isinstance(node, dict) and node.get(head) is not None:
        yield from _flags(node[head], rest, f"{prefix}{head}.")


def check_headline(name: str, chk: dict) -> str:
    """The figures that decide a check's ``passed``, in one line (the library table's "figures");
    for a failed check, followed by the deciding flags (:data:`DECIDING`) that are False."""
    text = _headline(name, chk)
    if chk.get("passed", True):
        return text
    failed = [k for p in DECIDING.get(name, ()) for k, v in _flags(chk, p.split(".")) if v is False]
    return text + (f" [failed: {', '.join(failed)}]" if failed else "")


def _headline(name: str, chk: dict) -> str:
    if name == "lemma2_rate":
        text = f"slope {_f(chk['slope'])} +- {_f(chk['slope_se'], 2)} (target -0.5, pass band [-0.6, -0.4])"
        fb = chk.get("far")
        if fb:
            text += (f"; far from the fixed point mean - theta_bar {_f(fb['bias_vs_theta_bar'], 3)} (allowance "
                     f"{_f(fb['allowance'], 2)}), mean - theta' {_f(fb['bias_vs_theta_prime'], 3)}")
        return text
    if name == "lemma3_coverage":
        text = (f"n={chk['n']}: coverage {_f(chk['coverage'], 3)} (tolerance +-{_f(chk['coverage_tolerance'], 2)}); "
                f"sandwich sd / MC sd {_f(chk['sd_ratio'], 4)}")
        lag = chk.get("lag")
        if lag:
            sw, hc0 = lag["by_cov_type"]["sandwich"], lag["by_cov_type"]["hc0"]
            text += (f"; lag task (n={lag['n']}): sandwich coverage {_f(sw['coverage'], 3)}, sd ratio "
                     f"{_f(sw['sd_ratio'], 4)} +- {_f(sw['sd_ratio_se'], 2)}; HC0 {_f(hc0['coverage'], 3)}, "
                     f"{_f(hc0['sd_ratio'], 4)}")
        return text
    if name == "theorem1_emps":
        d = ", ".join(f"{r['beta']:g}: {_f(r['distance'], 3)}" for r in chk["by_beta"])
        return (f"distance(theta_W, theta_E) {d}; n(theta_E - theta') {_f(chk['emps_normalized_step'], 3)} vs "
                f"natural gradient {_f(chk['natural_gradient'], 3)}")
    if name == "theorem2_laplace":
        parts = []
        for o in chk["by_order"]:
            v = o["variants"]
            parts.append(f"m={o['m']}: raw {_f(v['raw']['difference'][0], 3)} -> {_f(v['raw']['difference'][-1], 3)}, "
                         f"ln sumQ {_f(v['sum_q']['difference'][-1], 3)}, normalized {_f(v['normalized']['difference'][-1], 3)}")
        if chk.get("returns_residual_max") is not None:
            parts.append(f"eq. 7 residual of Q {_f(chk['returns_residual_max'], 2)}")
        lv = chk.get("learned_variance")
        if lv and lv.get("ic_error_max") is not None:
            parts.append(f"ic vs eq. 12 {_f(lv['ic_error_max'], 2)} (relative)")
        return "; ".join(parts)
    if name == "monotone_improvement":
        parts = [f"n={r['n']}: kernel's first step {_f(r.get('first_step'), 3)} vs closed form "
                 f"{_f(r.get('first_step_truth'), 3)}" for r in chk["by_n"]]
        k = chk.get("kernel")
        if k:
            parts.append(f"from {tuple(k['start'])}: {_f(k['step'], 3)} +- {_f(k['step_se'], 2)} vs {_f(k['step_truth'], 3)}; "
                         f"IC choices unlike wlps.selection's: {k['ic_disagreements']} of {k['ic_decisions']}")
        return "; ".join(parts)
    return ""


def _section(name: str, chk: dict, *header: str) -> list[str]:
    """The opening lines of a check's section: title, the statements it tests, its library
    criterion, then table header rows."""
    quoted = [f"> {c['section']}: \"{c['statement']}\" -- **{c['verdict']}**" for c in chk.get("claims", ())]
    return [f"## {name}", "", *[q for c in quoted for q in (c, "")], f"Library criterion: {chk['criterion']}.", "",
            *header]


def _coverage_rows(label: str, blk: dict) -> list[str]:
    """One table row per covariance type of a ``lemma3_coverage`` block (one n, or the contrast)."""
    rows = []
    for ct, v in blk["by_cov_type"].items():
        L = blk["maxlags"] if ct == "sandwich" else (0 if ct == "hc0" else "-")
        rows.append(f"| {label} | {ct} | {L} | {_f(v['coverage'], 3)} | +-{_f(blk['coverage_tolerance'], 2)} | "
                    f"{_f(v['sd_ratio'], 4)} | {_f(blk['mc_sd'], 3)} |")
    return rows


def verify_markdown(data: dict) -> str:
    """The text of ``verify.md``: a summary table, then one section of figures per check."""
    checks = data["checks"]
    cfg = data["config"]
    lines = [
        "# wlps verify: the paper's theory as executable checks",
        "",
        f"Seed {cfg['seed']}, c = {cfg['reward_offset']:g}, beta = {cfg['beta']:g}, behaviour policy "
        f"{tuple(cfg['behaviour'])}; wall time {data['timings']['wall_s']:.1f} s. {summary_line(data)}.",
        "",
        "## What the paper states, and what holds",
        "",
        "| claim | where | statement | verdict | figure | value | target | condition |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for _, c in claims_of(data):
        cells = (c["claim"], c["section"], f"\"{c['statement']}\"", f"**{c['verdict']}**", c["figure"], _value(c),
                 c["target"], c["condition"])
        lines.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    lines += [
        "",
        "## Does the library compute each part correctly?",
        "",
        "| check | library correct | criterion | figures | time (s) |",
        "|---|---|---|---|---|",
    ]
    for name, chk in checks.items():
        t = data["timings"]["by_check_s"].get(name, float("nan"))
        lines.append(f"| {name} | {'yes' if chk['passed'] else '**no**'} | {_cell(chk['criterion'])} | "
                     f"{_cell(check_headline(name, chk))} | {t:.1f} |")
    lines.append("")

    c = checks.get("lemma2_rate")
    if c:
        lines += _section("lemma2_rate", c,
                          "| n | RMSE | SE | sqrt(n) RMSE | bias theta_0 | bias theta_1 |", "|---|---|---|---|---|---|")
        for r in c["by_n"]:
            lines.append(f"| {r['n']} | {_f(r['rmse'])} | {_f(r['rmse_se'], 2)} | {_f(r['sqrt_n_rmse'])} | "
                         f"{_f(r['bias'][0], 2)} +- {_f(r['bias_se'][0], 2)} | {_f(r['bias'][1], 2)} +- {_f(r['bias_se'][1], 2)} |")
        lines += ["", f"Slope {_f(c['slope'])} +- {_f(c['slope_se'], 2)} over all n; "
                      f"{_f(c.get('slope_n_ge_1000'))} +- {_f(c.get('slope_n_ge_1000_se'), 2)} over n >= 1000.", ""]
        fb = c.get("far")
        if fb:
            lines += [f"Far from the fixed point (theta' = {tuple(fb['behaviour'])}, beta = {fb['beta']:g}, n = {fb['n']}, "
                      f"{fb['replications']} sequences): theta_bar - theta' = {_f(fb['step'])}.", "",
                      "| estimator | mean - theta_bar | mean - theta' | SE | allowance (z SE + 3/n) |", "|---|---|---|---|---|",
                      f"| WLPS (weights Q) | {_f(fb['bias_vs_theta_bar'], 3)} | {_f(fb['bias_vs_theta_prime'], 3)} | "
                      f"{_f(fb['bias_se'], 2)} | {_f(fb['allowance'], 2)} |",
                      f"| unweighted MLE (control) | {_f(fb['unit_weights_bias_vs_theta_bar'], 3)} | "
                      f"{_f(fb['unit_weights_bias_vs_theta_prime'], 3)} | | |", ""]
    c = checks.get("lemma3_coverage")
    if c:
        lines += _section("lemma3_coverage", c,
                          "| n | cov_type | maxlags | coverage (theta_0, theta_1) | tolerance | sd / MC sd | MC sd |",
                          "|---|---|---|---|---|---|---|")
        for b in c["by_n"]:
            lines += _coverage_rows(str(b["n"]), b)
        ct = c.get("contrast")
        if ct:
            lines += _coverage_rows(f"{ct['n']} (beta={ct['beta']:g}, c={ct['reward_offset']:g})", ct)
        lag = c.get("lag")
        if lag:
            lines += _coverage_rows(f"{lag['n']} (lag task: a={lag['a']:g}, beta={lag['beta']:g}, "
                                    f"c={lag['reward_offset']:g}, order 0)", lag)
        lines.append("")
        for b in list(c["by_n"]) + ([lag] if lag else []):
            if b.get("by_maxlags"):
                where = " in the lag task" if "a" in b else ""
                lines += [f"Sandwich bandwidth against its alternatives at n = {b['n']}{where} (rule: {b['maxlags']}):", "",
                          "| maxlags | coverage | sd / MC sd | SE |", "|---|---|---|---|"]
                for L, v in b["by_maxlags"].items():
                    lines.append(f"| {L}{' (rule)' if int(L) == b['maxlags'] else ''} | {_f(v['coverage'], 3)} | "
                                 f"{_f(v['sd_ratio'], 4)} | {_f(v['sd_ratio_se'], 2)} |")
                lines.append("")
        for b in c["by_n"]:
            lines.append(f"- n = {b['n']}: bias of theta_hat over its MC sd {_f(b['bias_over_sd'], 2)}.")
        if ct:
            lines.append(f"- The rows at beta = {ct['beta']:g}, c = {ct['reward_offset']:g} are reported only: the "
                         "weights depend strongly on the action there, and the model-based fisher covariance fails.")
        if lag:
            lines.append(f"- The lag task (x' = {lag['a']:g} x + u, r = {lag['reward_offset']:g} - x^2, "
                         f"u ~ N(0, 0.5), target 0 by symmetry; {_f(lag['negative_weight_share'], 2)} of the weights "
                         "are negative): the scores are serially correlated, so the sandwich must cover there and "
                         "HC0, without the lag terms, does not.")
        for b in list(c["by_n"]) + [x for x in (ct, lag) if x]:
            for ct_, v in b["by_cov_type"].items():
                if v.get("failed"):
                    lines.append(f"- n = {b['n']}, {ct_}: {v['failed']} fits without standard errors "
                                 f"(counted as not covering); the first: {v['failure']}")
        lines.append("")
    c = checks.get("theorem1_emps")
    if c:
        lines += _section("theorem1_emps", c,
                          f"n = {c['n']}, {c['sequences']} shared sequences; natural gradient g* = {_f(c['natural_gradient'])}; "
                          f"n (theta_E - theta') = {_f(c['emps_normalized_step'])} +- {_f(c['emps_normalized_step_se'], 2)}.",
                          "",
                          "| beta | distance W-E | WLPS step | EMPS/WLPS step | predicted norm(g*) / (n (1-beta) norm(d_W)) | (theta_W - theta')/(1-beta) sample | closed form at n | at large n | untruncated |",
                          "|---|---|---|---|---|---|---|---|---|")
        for r in c["by_beta"]:
            lines.append(
                f"| {r['beta']:g} | {_f(r['distance'], 3)} | {_f(r['wlps_step'], 3)} | {_f(r['step_ratio_emps_over_wlps'], 3)} | "
                f"{_f(r['predicted_step_ratio'], 3)} | {_f(r['wlps_normalized_step'][1], 3)} +- {_f(r['wlps_normalized_step_se'][1], 2)} | "
                f"{_f(r['wlps_normalized_step_truth_n'][1], 4)} | {_f(r['wlps_normalized_step_truth_large_n'][1], 4)} | "
                f"{_f(r['wlps_normalized_step_truth_untruncated'][1], 4)} |")
        lines.append("")
    c = checks.get("theorem2_laplace")
    if c:
        lines += _section("theorem2_laplace", c, f"Quadrature max error {_f(c['quadrature_max_error'], 2)}.", "")
        for o in c["by_order"]:
            lines += [f"### m = {o['m']}", "",
                      "| n | L(theta_hat) | raw D | pred. | ln sumQ D | pred. | normalized D | pred. |",
                      "|---|---|---|---|---|---|---|---|"]
            v = o["variants"]
            for i, n in enumerate(c["ns"]):
                lines.append(
                    f"| {n} | {_f(o['llf'][i])} | {_f(v['raw']['difference'][i])} | {_f(v['raw']['prediction'][i])} | "
                    f"{_f(v['sum_q']['difference'][i])} | {_f(v['sum_q']['prediction'][i])} | "
                    f"{_f(v['normalized']['difference'][i])} | {_f(v['normalized']['prediction'][i])} |")
            lim = ", ".join(f"c={k}: raw {_f(s['raw'])}, ln sumQ {_f(s['sum_q'])}, normalized {_f(s['normalized'])}"
                            for k, s in o["scale_limits"].items())
            lines += ["", f"Limits as n -> inf by reward offset: {lim}.", ""]
        lv = c.get("learned_variance")
        if lv:
            lines += [f"### Learned variance (m = {lv['m']}): the library's weighted_mle and wlps.selection.ic", "",
                      f"Max relative error of fit.llf: {_f(lv['llf_error_max'], 2)}.", "",
                      "| n | ln Z - Laplace(fit) | ln Z - ic(fit, raw) | ln Z - ic(fit, normalized) |", "|---|---|---|---|"]
            for i, n in enumerate(c["ns"]):
                lines.append(f"| {n} | {_f(lv['laplace_error'][i], 3)} +- {_f(lv['laplace_error_se'][i], 2)} | "
                             f"{_f(lv['ic_raw_difference'][i])} +- {_f(lv['ic_raw_difference_se'][i], 2)} | "
                             f"{_f(lv['ic_normalized_difference'][i])} +- {_f(lv['ic_normalized_difference_se'][i], 2)} |")
            lines.append("")
    c = checks.get("monotone_improvement")
    if c:
        lines += _section("monotone_improvement", c,
                          "| n | share improving | SE | first / last quarter | theta_1 part | eta start -> end | population share "
                          "| first step (kernel) | SE | first step (closed form) |",
                          "|---|---|---|---|---|---|---|---|---|---|")
        for r in c["by_n"]:
            lines.append(
                f"| {r['n']} | {_f(r['share_improving'], 3)} | {_f(r['share_improving_se'], 2)} | "
                f"{_f(r['share_improving_first_quarter'], 3)} / {_f(r['share_improving_last_quarter'], 3)} | "
                f"{_f(r['share_gain_part_improving'], 3)} | {_f(r['eta_start'])} -> {_f(r['eta_end_mean'])} | "
                f"{_f(r['population_share_improving'], 3)} | {_f(r.get('first_step'), 3)} | {_f(r.get('first_step_se'), 2)} | "
                f"{_f(r.get('first_step_truth'), 3)} |")
        k = c.get("kernel")
        if k:
            lines += ["", f"The fused kernel: one update from {tuple(k['start'])} at beta = {k['beta']:g}, n = {k['n']}, "
                          f"{k['trials']} chains: {_f(k['step'], 3)} +- {_f(k['step_se'], 2)} against the closed form "
                          f"{_f(k['step_truth'], 3)}; Algorithm 2 (orders 0-2, IC): {k['ic_disagreements']} of "
                          f"{k['ic_decisions']} choices differ from wlps.selection's on the kernel's own weighted "
                          f"log-likelihoods (shares by order {_f(k['ic_share_order'], 3)})."]
        d = c["population_to_fixed_point"]
        lines += ["", f"Population map from {tuple(d['start'])} to its fixed point {_f(d['fixed_point_theta1'])}: "
                      f"{d['non_improving_steps']} of {d['iterations']} steps do not improve eta, the first at theta_1 = "
                      f"{_f(d['theta1_at_first_non_improving'])} (band {_f(c['band_theta1'])}); eta lost there "
                      f"{_f(d['eta_loss_inside_band'], 3)}.", ""]
    return "\n".join(lines) + "\n"


def verify_figures(data: dict) -> dict:
    """The plots of the checks present in ``data``: ``{file name: matplotlib Figure}``.

    The figures are drawn on the Agg canvas (no pyplot, no global backend), at ``DPI``;
    ``fig.savefig(path)`` writes one.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figures = {}
    checks = data["checks"]

    def add(fig, name):
        FigureCanvasAgg(fig)
        fig.tight_layout()
        figures[name] = fig

    c = checks.get("lemma2_rate")
    if c:
        fig = Figure(figsize=(5.5, 4), dpi=DPI)
        ax = fig.add_subplot()
        n = np.array([r["n"] for r in c["by_n"]], dtype=float)
        y = np.array([r["rmse"] for r in c["by_n"]])
        e = np.array([r["rmse_se"] for r in c["by_n"]])
        ax.errorbar(n, y, yerr=2 * e, fmt="o-", label=f"RMSE (slope {c['slope']:.3f})")
        ax.plot(n, y[-1] * np.sqrt(n[-1] / n), "k--", label="slope -1/2")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("n")
        ax.set_ylabel(r"RMSE of $\hat\theta_n - \bar\theta_n$")
        ax.set_title("Lemma 2: rate of the WLPS estimate")
        ax.legend()
        add(fig, "verify_rate.png")

    c = checks.get("lemma3_coverage")
    if c:
        labels, cov0, cov1, r0, r1 = [], [], [], [], []
        blocks = list(c["by_n"]) + [c[k] for k in ("contrast", "lag") if c.get(k)]
        for blk in blocks:
            tag = f"n={blk['n']}" + (f" b={blk['beta']:g} c={blk['reward_offset']:g}" if "beta" in blk else "")
            tag += f" lag a={blk['a']:g}" if "a" in blk else ""
            for ct, v in blk["by_cov_type"].items():
                labels.append(f"{ct} {tag}")
                cov0.append(v["coverage"][0])
                cov1.append(v["coverage"][-1])  # the order-0 fit of the lag task has one parameter
                r0.append(v["sd_ratio"][0])
                r1.append(v["sd_ratio"][-1])
        fig = Figure(figsize=(max(9.0, 1.25 * len(labels)), 4.5), dpi=DPI)
        a, b = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        x = np.arange(len(labels))
        lvl, tol = c["level"], c["coverage_tolerance"]
        a.bar(x - 0.2, cov0, 0.4, label=r"$\theta_0$")
        a.bar(x + 0.2, cov1, 0.4, label=r"$\theta_1$")
        a.axhspan(lvl - tol, lvl + tol, color="grey", alpha=0.3, label="binomial tolerance")
        a.set_ylim(max(0.5, min(min(cov0), min(cov1), lvl - tol) - 0.02), 1.0)
        a.set_xticks(x, labels, fontsize=6, rotation=90)
        a.set_title(f"Lemma 3: coverage of {100 * lvl:g} % intervals")
        a.legend(fontsize=7)
        b.bar(x - 0.2, r0, 0.4)
        b.bar(x + 0.2, r1, 0.4)
        sd_tol = float(data["config"].get("sd_tolerance", 0.1))
        b.axhspan(1.0 - sd_tol, 1.0 + sd_tol, color="grey", alpha=0.3)
        b.axhline(1.0, color="k", lw=0.8)
        finite = [r for r in r0 + r1 if math.isfinite(r)] or [1.0]  # a fit without standard errors has none
        b.set_ylim(min(0.8, min(finite) - 0.02), max(1.2, max(finite) + 0.02))
        b.set_xticks(x, labels, fontsize=6, rotation=90)
        b.set_title("estimated sd / Monte Carlo sd")
        add(fig, "verify_coverage.png")

    c = checks.get("theorem1_emps")
    if c:
        fig = Figure(figsize=(9, 4), dpi=DPI)
        a, b = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        beta = np.array([r["beta"] for r in c["by_beta"]])
        x = 1.0 - beta
        a.plot(x, [r["distance"] for r in c["by_beta"]], "o-", label=r"$|\hat\theta_W - \hat\theta_E|$ (same samples)")
        a.plot(x, [r["wlps_step"] for r in c["by_beta"]], "s--", label=r"WLPS step $|\hat\theta_W - \theta'|$")
        a.axhline(c["by_beta"][0]["emps_step"], color="k", ls=":", label=r"EMPS step $|\hat\theta_E - \theta'|$")
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel(r"$1 - \beta$")
        a.legend(fontsize=7)
        a.set_title(f"Theorem 1 at n = {c['n']}")
        g = c["natural_gradient"][1]
        b.plot(x, [r["wlps_normalized_step_truth_large_n"][1] for r in c["by_beta"]], "o-",
               label=fr"WLPS $(\bar\theta_W-\theta')_1/(1-\beta)$, n = {c['truth_n']}")
        b.plot(x, [r["wlps_normalized_step_truth_n"][1] for r in c["by_beta"]], "o--",
               label=fr"same, n = {c['n']} (truncation)")
        b.axhline(g, color="k", label="natural gradient $g^*_1$")
        e, se = c["emps_normalized_step"][1], c["emps_normalized_step_se"][1]
        b.axhspan(e - 2 * se, e + 2 * se, color="C2", alpha=0.3, label=r"EMPS $n(\hat\theta_E-\theta')_1$ $\pm$ 2 SE")
        b.set_xscale("log")
        b.set_xlabel(r"$1 - \beta$")
        b.legend(fontsize=7)
        b.set_title("normalised steps")
        add(fig, "verify_emps.png")

    c = checks.get("theorem2_laplace")
    if c:
        orders = c["by_order"]
        fig = Figure(figsize=(4.5 * len(orders), 4), dpi=DPI)
        ns = np.array(c["ns"], dtype=float)
        for i, o in enumerate(orders):
            ax = fig.add_subplot(1, len(orders), i + 1)
            for v, style in (("raw", "o-"), ("sum_q", "s-"), ("normalized", "^-")):
                d = o["variants"][v]
                ax.errorbar(ns, d["difference"], yerr=2 * np.asarray(d["difference_sd"]), fmt=style,
                            label={"raw": r"$\ln Z - L + \frac{m}{2}\ln n$ (paper)",
                                   "sum_q": r"$\ln Z - L + \frac{m}{2}\ln\sum Q$",
                                   "normalized": "normalized weights"}[v])
                ax.plot(ns, d["prediction"], "k:", lw=0.8)
            ax.set_xscale("log")
            ax.set_xlabel("n")
            ax.set_title(f"Theorem 2, m = {o['m']} (dotted: closed form)")
            ax.legend(fontsize=7)
        add(fig, "verify_laplace.png")

    c = checks.get("monotone_improvement")
    if c:
        fig = Figure(figsize=(5.5, 4), dpi=DPI)
        ax = fig.add_subplot()
        for r in c["by_n"]:
            ax.plot(r["eta_mean_path"], label=f"mean over chains, n = {r['n']} (share {r['share_improving']:.2f})")
            ax.plot(r["population_eta_path"], "k:", lw=0.8)
        ax.axhline(c["eta_optimum"], color="grey", ls="--", label=r"$\eta^*$")
        ax.set_xlabel("iteration")
        ax.set_ylabel(r"$\eta(\theta_t)$")
        ax.set_title("WLPS: analytic expected reward (dotted: population map)")
        ax.legend(fontsize=7)
        add(fig, "verify_monotone.png")
    return figures
