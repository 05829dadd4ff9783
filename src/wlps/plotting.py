"""Figures drawn from saved result data (never from live runs).

Figures are built on :class:`matplotlib.figure.Figure` directly, not through pyplot: nothing here
selects a backend or touches pyplot's global figure registry (a PNG needs neither), and
matplotlib is imported only when a figure is drawn.

:class:`PlotHelper` draws them in a helper process (``python -m wlps.plotting``) that imports
matplotlib while the caller computes, then draws from the saved JSON files.
"""

from __future__ import annotations

import json
import subprocess
import sys
import weakref

import numpy as np

__all__ = ["plot_learn", "plot_figure1", "plot_selection", "plot_gym_run", "new_figure", "save_figure",
           "write_png", "PlotHelper", "PLOTS"]

#: Resolution of every PNG written here.
DPI = 110


def new_figure(figsize):
    """A standalone figure (no pyplot, no backend chosen)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def save_figure(fig, path, margins: dict | None = None) -> None:
    """Lay out and write ``fig`` as PNG (fast zlib level: the files are plots, not archives).

    ``margins`` (``Figure.subplots_adjust`` arguments) fixes the layout of a figure whose text
    is known in advance; without it ``tight_layout`` measures the text, which costs one more
    draw (~40 % of a figure's time).
    """
    if margins is None:
        fig.tight_layout()
    else:
        fig.subplots_adjust(**margins)
    write_png(fig, path, dpi=DPI, pil_kwargs={"compress_level": 1})


def write_png(fig, path, **savefig_kw) -> None:
    """Write ``fig`` as a PNG atomically, like every result file (:func:`wlps.store.write_bytes`:
    a temp file in the same folder, fsync, rename, the same file mode): a full disk or a crash
    leaves the old file or none, never a partial PNG."""
    import io

    from .store import write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_kw)
    write_bytes(path, buf.getvalue())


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
    fig = new_figure((11, 4))
    a, b = fig.subplots(1, 2)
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
    save_figure(fig, path)


def plot_figure1(data: dict, path) -> None:
    """figure1.png: grouped bars per order k, IC (left) beside WLL (right), plus diverged trials."""
    arms = data["arms"]
    orders = list(arms["ic"]["counts"])
    labels = [f"k={k}" for k in orders] + ["diverged"]
    ic = [arms["ic"]["counts"][k] for k in orders] + [arms["ic"]["diverged"]]
    wl = [arms["wll"]["counts"][k] for k in orders] + [arms["wll"]["diverged"]]
    x = np.arange(len(labels))
    fig = new_figure((7.5, 4))
    ax = fig.subplots()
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
    learner = cfg.get("learner", "paper")
    rule = "" if learner == "paper" and cfg.get("select_every", 1) == 1 else (
        f"; {learner} learner, criterion over {cfg.get('select_every', 1)} batches")
    ax.set_title(
        f"Selected polynomial order after {cfg['iterations']} iterations ({cfg['trials']} trials){rule}\n"
        f"reading ({cfg['reading']}), {cfg['weights']} weights, c={t['reward_offset']:g}, "
        f"|x|<={t['reset_bound']}, |u|<={t['action_bound']}, beta={cfg['beta']}, n={cfg['samples']}",
        fontsize=9)
    ax.legend()
    save_figure(fig, path, margins={"left": 0.09, "right": 0.985, "bottom": 0.1, "top": 0.87})


def plot_selection(data: dict, path) -> None:
    """selection.png: the frequency of each order k over the iterations, for both arms."""
    arms = data["arms"]
    fig = new_figure((11, 4))
    axes = fig.subplots(1, 2, sharey=True)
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
    save_figure(fig, path, margins={"left": 0.06, "right": 0.99, "bottom": 0.13, "top": 0.93, "wspace": 0.05})


#: The plots a :class:`PlotHelper` can draw: name -> function(data, path).
PLOTS = {"learn": plot_learn, "figure1": plot_figure1, "selection": plot_selection}


def plot_gym_run(data: dict, path) -> None:
    """run.png of ``wlps run``: mean episode return per iteration against env steps, each point
    coloured by the model selected on that iteration, and the final evaluation (mean +- sd).
    For a race, every candidate's curve (the return of its batch of each round) against the
    run's env steps, each labelled with why it left, and the steps when one was left."""
    its = data["iterations"]
    x = np.array([r["env_steps"] for r in its], dtype=float)
    y = np.array([np.nan if r["mean_episode_return"] is None else r["mean_episode_return"] for r in its])
    sel = [r["selected"] for r in its]
    fig = new_figure((8, 4.2))
    ax = fig.subplots()
    race = data.get("race")
    if race:  # every candidate's curve on the run's steps, its window score's bounds, where it left
        drops = {d["name"]: d for d in race["dropped"]}
        for k, name in enumerate(race["candidates"]):
            yk = np.array([np.nan if r["batch_return"][k] is None else r["batch_return"][k] for r in race["rounds"]])
            ok = np.isfinite(yk)
            why = f" (dropped, {drops[name]['reason']})" if name in drops else " (winner)"
            ax.plot(x[ok], yk[ok], color=f"C{k}", lw=1.5 if name == race["winner"] else 1,
                    marker="o", ms=2.5, label=f"{name}{why}", zorder=2)
        if race["decided_at_env_steps"] >= 0:
            ax.axvline(race["decided_at_env_steps"], color="0.4", ls=":", lw=1,
                       label=f"one candidate left ({race['decided_at_env_steps']} steps)")
    else:
        ax.plot(x, y, color="0.6", lw=1, zorder=1)
        for k, name in enumerate(dict.fromkeys(s for s in sel if s is not None)):
            m = np.array([s == name for s in sel])
            ax.scatter(x[m], y[m], s=22, color=f"C{k}", label=f"selected {name}", zorder=2)
    ev = data["evaluation"]
    ax.axhline(ev["mean_return"], color="k", ls="--", lw=1,
               label=f"final policy: {ev['mean_return']:.1f} +- {ev['std_return']:.1f} "
                     f"({ev['episodes']} episodes)")
    ax.set_xlabel("env steps (training)")
    ax.set_ylabel("mean episode return")
    c = data["config"]
    method = data.get("method", f"learner {c['learner']}, criterion {c['criterion']}")  # older run.json
    ax.set_title(f"{data['env']}: {method}, seed {c['seed']}", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    save_figure(fig, path)


class PlotHelper:
    """Draw figures from saved JSON in a helper process started ahead of time.

    Importing matplotlib costs ~0.3 s, a tenth of a whole ``wlps figure1``. Started when a run
    begins, the helper imports it on another core while this process imports numba and runs
    the kernel; :meth:`draw` then hands it the saved files and waits. Plots are drawn from the
    files, never from live objects. If the helper cannot draw (it failed to start, crashed,
    or matplotlib is missing), :meth:`draw` draws in this process instead, which raises the
    real error if there is one.
    """

    def __init__(self):
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "wlps.plotting"], stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        except OSError:
            self._proc = None
        else:  # an unused helper ends with its owner
            weakref.finalize(self, _close, self._proc)

    def draw(self, jobs) -> None:
        """Draw ``jobs``, a sequence of ``(plot name, json path, png path)`` (see ``PLOTS``)."""
        jobs = [(name, str(src), str(dst)) for name, src, dst in jobs]
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                proc.communicate(json.dumps(jobs) + "\n", timeout=120)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()
            if proc.returncode == 0:
                return
        _draw_jobs(jobs)


def _close(proc) -> None:
    """End an unused helper at once (it has nothing to write) and release its pipes."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for pipe in (proc.stdin, proc.stderr):
        if pipe is not None:
            pipe.close()


def _draw_jobs(jobs) -> None:
    for name, src, dst in jobs:
        with open(src, "rb") as f:
            PLOTS[name](json.loads(f.read()), dst)


def _serve() -> int:
    """The helper's side: import matplotlib now, then draw the jobs read from stdin."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401

    line = sys.stdin.readline()
    if not line.strip():
        return 0  # the owner finished without plots
    _draw_jobs(json.loads(line))
    return 0


if __name__ == "__main__":
    sys.exit(_serve())
