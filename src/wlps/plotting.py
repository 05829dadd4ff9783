"""Figures drawn from saved result data (never from live runs)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_learn"]


def plot_learn(data: dict, path) -> None:
    """learn.png: theta_1 (median, IQR) and excess mean-policy cost against iterations."""
    curve = data["curve"]
    it = np.array([c["iteration"] for c in curve])
    med = np.array([c["theta1_median"] for c in curve])
    q25 = np.array([c["theta1_q25"] for c in curve])
    q75 = np.array([c["theta1_q75"] for c in curve])
    ex = np.array([c["excess_cost_median"] for c in curve], dtype=float)
    ex25 = np.array([c["excess_cost_q25"] for c in curve], dtype=float)
    ex75 = np.array([c["excess_cost_q75"] for c in curve], dtype=float)
    opt = data["optimum"]
    cfg = data["config"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.fill_between(it, q25, q75, alpha=0.3, label="IQR over trials")
    a.plot(it, med, label="median")
    a.axhline(opt["theta1"], color="k", ls="--", label=f"optimum -K = {opt['theta1']:.4f}")
    a.set_xlabel("iteration")
    a.set_ylabel(r"$\theta_1$")
    a.legend()
    a.set_title(r"WLPS (Algorithm 1): learned $\theta_1$")
    floor = 1e-6
    b.fill_between(it, np.maximum(ex25, floor), np.maximum(ex75, floor), alpha=0.3)
    b.plot(it, np.maximum(ex, floor))
    b.set_yscale("log")
    b.set_xlabel("iteration")
    b.set_ylabel("excess mean-policy cost")
    b.axhline(0.01 * opt["mean_policy_cost"], color="k", ls=":", label="1 % of optimum")
    b.legend()
    b.set_title("excess cost over the Riccati optimum (median, IQR)")
    fig.suptitle(
        f"{cfg['trials']} trials x {cfg['iterations']} iterations x {cfg['samples']} samples, "
        f"beta={cfg['beta']}, c={cfg['task']['reward_offset']}, order {cfg['order']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_figure1(data: dict, path) -> None:
    """figure1.png: grouped bars per order k, IC (left) beside WLL (right), plus diverged trials."""
    arms = data["arms"]
    orders = list(arms["ic"]["counts"])
    labels = [f"k={k}" for k in orders] + ["diverged"]
    ic = [arms["ic"]["counts"][k] for k in orders] + [arms["ic"]["diverged"]]
    wl = [arms["wll"]["counts"][k] for k in orders] + [arms["wll"]["diverged"]]
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(7.5, 4))
    ax.bar(x - 0.2, ic, width=0.4, label="IC (eq. 12)", color="tab:blue")
    ax.bar(x + 0.2, wl, width=0.4, label="weighted log-likelihood", color="tab:orange")
    for xi, v in zip(x - 0.2, ic):
        ax.text(xi, v, str(v), ha="center", va="bottom", fontsize=7)
    for xi, v in zip(x + 0.2, wl):
        ax.text(xi, v, str(v), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, labels)
    ax.set_ylabel("trials")
    cfg = data["config"]
    t = cfg["task"]
    ax.set_title(
        f"Selected polynomial order after {cfg['iterations']} iterations ({cfg['trials']} trials)\n"
        f"reading ({cfg['reading']}), {cfg['weights']} weights, c={t['reward_offset']:g}, "
        f"|x|<={t['reset_bound']}, |u|<={t['action_bound']}, beta={cfg['beta']}, n={cfg['samples']}",
        fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_selection(data: dict, path) -> None:
    """selection.png: the frequency of each order k over the iterations, for both arms."""
    arms = data["arms"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, (arm, title) in zip(axes, (("ic", "IC (eq. 12)"), ("wll", "weighted log-likelihood"))):
        freq = arms[arm]["frequency_by_iteration"]
        it = np.arange(1, len(freq) + 1)
        for k in arms[arm]["counts"]:
            ax.plot(it, [f[k] for f in freq], label=f"k={k}")
        div = np.asarray(arms[arm]["diverged_by_iteration"]) / data["config"]["trials"]
        ax.plot(it, div, "k--", label="stopped (diverged)")
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("share of trials")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
