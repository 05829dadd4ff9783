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
