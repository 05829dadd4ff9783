"""Every ``wlps bench`` target runs from the command line at a small scale and exits 0 with its
table; bad sizes are refused in one line with exit 2 before any work."""

from __future__ import annotations

import re

import pytest

from wlps.cli import main


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _seconds(line: str) -> float:
    return float(re.search(r"(-?\d+\.\d+) s\b", line).group(1))


def test_bench_figure1_prints_the_split_and_the_ratio_against_numpy(capsys):
    # --repeats 1 used to reuse one --out for two runs (the second start refused, exit 2)
    code, out, err = _run(["bench", "figure1", "--trials", "6", "--iterations", "3", "--repeats", "1",
                           "--baseline-trials", "2"], capsys)
    assert code == 0, err
    lines = out.splitlines()
    whole = float(re.search(r"fresh runs .*?: (\d+\.\d+) s wall", out).group(1))
    at = next(i for i, ln in enumerate(lines) if ln.startswith("split of the wall time"))
    split = {ln.strip().rsplit("  ", 1)[0].strip(): _seconds(ln) for ln in lines[at + 1: at + 8]}
    assert [k.split(" (")[0] for k in split] == [
        "start-up", "imports of the figure-1 code", "kernel load", "kernel", "summary", "writing figure1.json",
        "plotting"]
    # the phases are parts of one process's wall time: none negative, their sum that wall time
    # (the start-up is the rest, so with one run the sum is exact but for the printed rounding:
    # eight numbers to 0.005 each)
    assert all(v >= 0 for k, v in split.items() if not k.startswith("start-up")), split
    assert sum(split.values()) == pytest.approx(whole, abs=8 * 0.005 + 1e-9), (split, whole)
    ratio = re.search(r"the whole wlps figure1 process takes (\d+\.\d+) s against ~(\d+\.\d+) s .*?\((\d+\.\d+)x\)",
                      out)
    assert ratio and float(ratio.group(1)) == pytest.approx(whole, abs=0.01)
    assert float(ratio.group(3)) == pytest.approx(float(ratio.group(2)) / whole, rel=0.05, abs=0.1)


@pytest.mark.parametrize("argv,says", [
    (["--repeats", "0"], "repeats must be an integer >= 1; got 0"),
    (["--repeats", "-1"], "repeats must be an integer >= 1; got -1"),
    (["--baseline-trials", "0"], "baseline_trials must be an integer >= 1; got 0"),
    (["--trials", "0"], "trials"),
    (["--seeds", "3"], "bench figure1 does not take --seeds"),
])
def test_bench_figure1_refuses_bad_sizes_in_one_line(argv, says, capsys):
    code, out, err = _run(["bench", "figure1", *argv], capsys)
    assert code == 2 and out == ""
    assert err.startswith("wlps bench: error: ") and says in err and err.count("\n") == 1, err


def test_bench_core_prints_its_three_paths(capsys):
    code, out, err = _run(["bench", "core", "--trials", "4", "--iterations", "2", "--samples", "20",
                           "--baseline-trials", "2"], capsys)
    assert code == 0, err
    rows = [ln for ln in out.splitlines() if ln.startswith(("fused", "numpy", "generic"))]
    assert [r.split()[0] for r in rows] == ["fused", "numpy,", "generic"]
    assert [int(re.search(r"\s(\d+)\s", r[34:]).group(1)) for r in rows] == [4, 2, 2]  # trials of each path


def test_bench_gym_runs_from_the_command_line(capsys):
    code, out, err = _run(["bench", "gym", "--env", "Pendulum-v1", "--n-envs", "2", "--steps", "3200",
                           "--samples", "400", "--repeats", "1"], capsys)
    assert code == 0, err
    assert re.search(r"ratio training / raw: \d+\.\d\d", out), out


def test_bench_learning_runs_from_the_command_line(tmp_path, monkeypatch, capsys):
    from wlps.experiments import bench_learning as bl

    real = bl.run_learning_bench
    monkeypatch.setattr(bl, "run_learning_bench",  # the command's path at 2 iterations, two methods
                        lambda seeds, progress=None: real(seeds=seeds, n_iter=2, methods=["wlps", "pgpe"],
                                                          progress=progress))
    code, out, err = _run(["bench", "learning", "--seeds", "1", "--out", str(tmp_path / "bl")], capsys)
    assert code == 0, err
    assert [ln.split()[0] for ln in out.splitlines()[1:3]] == ["wlps", "pgpe"]
    assert {p.name for p in (tmp_path / "bl").iterdir()} >= {"learning.json", "learning.md", "learning.png"}


def test_bench_model_based_runs_from_the_command_line(tmp_path, monkeypatch, capsys):
    import numpy as np

    from wlps.experiments import bench_model_based as mb

    real = mb.run_model_based_bench
    tiny = {"n_iter": 3, "n_samples": 50, "chunk": 1,
            "best_kwargs": {"gains": np.linspace(-1.2, -0.6, 7), "chains": 3, "steps": 300, "burn_in": 50,
                            "window": 0.25},
            "variance_kwargs": {"replicates": 5, "n": 50}}
    monkeypatch.setattr(mb, "run_model_based_bench", lambda seeds, progress=None, **kw: real(
        seeds=seeds, progress=progress, **{**kw, **tiny}))
    code, out, err = _run(["bench", "model-based", "--seeds", "2", "--out", str(tmp_path / "mb")], capsys)
    assert code == 0, err
    assert "wlps bench model-based: 2 seeds x 3 learners x 2 cases" in out
    assert {p.name for p in (tmp_path / "mb").iterdir()} >= {"model_based.json", "model_based.md",
                                                              "model_based.png"}


def test_race_overhead_weighs_each_candidates_own_rate_by_its_steps_in_the_race():
    """The race-overhead benchmark's expected time is the sum over the candidates of the env
    steps each took in the race times its own per-step wall time alone (the shared first batch at
    the first candidate's rate), and its ratio is the race's wall time over that."""
    from wlps.experiments.bench_gym import race_overhead

    lines = []
    got = race_overhead("CartPole-v1", "poly:1,poly:2", iterations=6, samples=400, n_envs=2, repeats=1,
                        out=lines.append)
    (row,) = got["rows"]
    steps, rate = row["candidate_steps"], row["per_step_us"]
    assert set(steps) == set(rate) == {"poly:1", "poly:2"}
    assert row["first_batch_steps"] + sum(steps.values()) == row["samples"]
    assert all(n > 0 for n in steps.values())  # both raced for at least their first own batch
    expected = 1e-6 * (row["first_batch_steps"] * rate["poly:1"] + sum(steps[k] * rate[k] for k in steps))
    assert row["expected_s"] == pytest.approx(expected, rel=1e-12)
    assert got["ratio"] == pytest.approx(row["race_wall_s"] / row["expected_s"], rel=1e-12)
    assert got["cpu_ratio"] == pytest.approx(row["race_cpu_s"] / row["expected_cpu_s"], rel=1e-12)
    assert lines[-1].startswith("race / candidates alone, per env step: median")
