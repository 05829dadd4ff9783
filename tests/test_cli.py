"""The command line: outputs and one-line typed errors with exit code 2."""

import json
import os
import sys

import pytest

from wlps.cli import main


def run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_learn_writes_json_with_the_optimum(tmp_path, capsys):
    code, out, err = run(["learn", "--trials", "8", "--iterations", "5", "--samples", "50",
                          "--out", str(tmp_path)], capsys)
    assert code == 0, err
    d = json.loads((tmp_path / "learn.json").read_text())
    assert abs(d["optimum"]["theta1"] - (-0.6152512)) < 5e-8
    assert len(d["final"]["theta1"]) == 8
    assert len(d["curve"]) == 6
    assert {"iteration", "theta1_median", "theta1_q25", "theta1_q75", "excess_cost_median"} <= set(d["curve"][0])
    assert (tmp_path / "learn.png").stat().st_size > 0
    assert json.loads((tmp_path / "manifest.json").read_text())["seed"] == 0


def test_figure1_writes_outputs(tmp_path, capsys):
    code, out, err = run(["figure1", "--trials", "6", "--iterations", "4", "--samples", "60",
                          "--out", str(tmp_path)], capsys)
    assert code == 0, err
    d = json.loads((tmp_path / "figure1.json").read_text())
    for arm in ("ic", "wll"):
        assert set(d["arms"][arm]["counts"]) == {"1", "2", "3", "4", "5"}
        assert sum(d["arms"][arm]["counts"].values()) + d["arms"][arm]["diverged"] == 6
        assert len(d["arms"][arm]["frequency_by_iteration"]) == 4
    for f in ("figure1.png", "selection.png", "manifest.json"):
        assert (tmp_path / f).stat().st_size > 0
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert {"wlps_version", "git_commit", "seed", "wall_time_s", "platform"} <= set(m)


@pytest.mark.parametrize("argv, needle", [
    (["learn", "--samples", "0"], "samples"),
    (["learn", "--beta", "1.5"], "beta"),
    (["learn", "--trials", "-1"], "trials"),
    (["learn", "--env", "lqgg"], "Did you mean 'lqg'"),
    (["learn", "--env", "nosuch-env"], "Did you mean 'lqg'"),
    (["learn", "--samples", "abc"], "--samples"),
    (["learn", "--reward-offset", "nan"], "reward_offset"),
    (["figure1", "--orders", "0"], "orders"),
    (["figure1", "--orders", "x"], "--orders"),
    (["figure1", "--orders", "5-1"], "empty"),
    (["figure1", "--reading", "c"], "--reading"),
    (["figure1", "--start", "0,-0.5,0.1", "--orders", "1-3"], "start has 3"),
    (["figure1", "--reset-bound", "2e6"], "reset_bound"),
])
def test_bad_input_one_line_exit_2(argv, needle, tmp_path, capsys):
    code, out, err = run(argv + ["--out", str(tmp_path / "x")], capsys)
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert needle in lines[0]
    assert "Traceback" not in err


def test_help_lists_every_command(capsys):
    code, out, err = run(["--help"], capsys)
    assert code == 0, err
    for command in ("learn", "figure1", "verify", "bench"):
        assert command in out


def test_bench_takes_repeats():
    from wlps.cli import build_parser

    args = build_parser().parse_args(["bench", "figure1", "--repeats", "3"])
    assert (args.what, args.repeats) == ("figure1", 3)


def _figure1_json(tmp_path, capsys):
    code, _, err = run(["figure1", "--trials", "3", "--iterations", "2", "--samples", "40",
                        "--out", str(tmp_path)], capsys)
    assert code == 0, err
    return tmp_path / "figure1.json"


def test_plot_helper_draws_from_the_saved_json(tmp_path, capsys):
    from wlps.plotting import PlotHelper

    src = _figure1_json(tmp_path, capsys)
    PlotHelper().draw([("figure1", src, tmp_path / "a.png"), ("selection", src, tmp_path / "b.png")])
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "b.png").stat().st_size > 0


def test_plot_helper_falls_back_to_this_process_when_the_helper_dies(tmp_path, capsys):
    from wlps.plotting import PlotHelper

    src = _figure1_json(tmp_path, capsys)
    helper = PlotHelper()
    helper._proc.kill()
    helper.draw([("figure1", src, tmp_path / "a.png")])
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"


# ------------------------------------------------------------------ failures: see tests/test_failures.py
FIG_SMALL = ["figure1", "--trials", "8", "--iterations", "3", "--samples", "40", "--chunk-size", "2"]


def test_overwrite_replaces_and_resume_continues_the_run(tmp_path, capsys):
    assert run(FIG_SMALL + ["--out", str(tmp_path)], capsys)[0] == 0
    assert run(FIG_SMALL + ["--out", str(tmp_path), "--resume"], capsys)[0] == 0
    assert run(FIG_SMALL + ["--out", str(tmp_path), "--seed", "3", "--overwrite"], capsys)[0] == 0
    assert json.loads((tmp_path / "run.json").read_text())["config"]["seed"] == 3
    assert json.loads((tmp_path / "figure1.json").read_text())["config"]["seed"] == 3


# ------------------------------------------------------------------ every failure is one line
LEARN_SMALL = ["learn", "--trials", "4", "--iterations", "2", "--samples", "30"]


@pytest.mark.parametrize("argv, env", [(["--debug"] + LEARN_SMALL, None),
                                       (LEARN_SMALL + ["--debug"], None),
                                       (LEARN_SMALL, "1")])
def test_debug_shows_the_traceback(argv, env, tmp_path, monkeypatch):
    from wlps import ParameterError

    (tmp_path / "afile").write_text("")
    if env is None:
        monkeypatch.delenv("WLPS_DEBUG", raising=False)
    else:
        monkeypatch.setenv("WLPS_DEBUG", env)
    with pytest.raises(ParameterError, match="is a file"):
        main(argv + ["--out", str(tmp_path / "afile")])


def test_sensitivity_table_has_eight_cells_in_every_row():
    import re

    from wlps.cli import sensitivity_markdown
    from wlps.experiments.figure1 import SENSITIVITY_ROWS, Figure1Config

    row = {"ic_k1_share": 0.5, "ic_mode": 1, "ic_diverged_rate": 0.0, "wll_k1_share": 0.1,
           "wll_mode": None, "wll_diverged_rate": 0.0, "share_samples_with_negative_weights": 0.0,
           "ic_counts": [1], "wll_counts": [1]}
    rows = [dict(row, label=label) for label, _ in SENSITIVITY_ROWS]
    assert any("|" in r["label"] for r in rows)  # the case under test is present
    table = [ln for ln in sensitivity_markdown(rows, Figure1Config()).splitlines() if ln.startswith("|")]
    assert len(table) == 2 + len(rows)
    for ln in table:
        assert len(re.split(r"(?<!\\)\|", ln)) == 8 + 2, ln  # 8 cells between 9 bare bars


def _generated_bad_values():
    """A value outside the declared constraint of every numeric flag of learn and figure1."""
    from wlps.cli import _floats, _opt_float, _orders, build_parser

    bad = {int: "-1", float: "nan", _opt_float: "nan", _floats: "nan,0", _orders: "0"}
    special = {"--n-jobs": "0"}  # -1 may come to mean all cores (joblib's convention)
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for command in ("learn", "figure1"):
        for action in sub.choices[command]._actions:
            if action.option_strings and action.type in bad:
                flag = action.option_strings[0]
                yield pytest.param(command, flag, special.get(flag, bad[action.type]), action.dest,
                                   id=f"{command}{flag}")


@pytest.mark.parametrize("command, flag, value, dest", list(_generated_bad_values()))
def test_every_numeric_flag_is_refused_out_of_range_before_any_write(command, flag, value, dest,
                                                                     tmp_path, capsys):
    code, _, err = run([command, "--trials", "2", "--iterations", "2", "--samples", "30",
                        flag, value, "--out", str(tmp_path / "new")], capsys)
    lines = err.strip().splitlines()
    assert (code, len(lines)) == (2, 1), err
    assert dest.split("_")[0] in lines[0] or flag in lines[0], lines[0]
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("argv, needle", [
    (["bench", "figure1", "--samples", "5"], "--samples"),
    (["bench", "figure1", "--seeds", "5", "--samples", "3", "--iterations", "3"], "--samples, --seeds"),
    (["bench", "core", "--seeds", "3"], "--seeds"),
    (["bench", "learning", "--repeats", "2"], "--repeats"),
    (["bench", "--out", "x"], "--out"),  # the default target is core
])
def test_bench_refuses_the_flags_of_another_target(argv, needle, capsys):
    code, out, err = run(argv, capsys)
    lines = err.strip().splitlines()
    assert (code, len(lines), out) == (2, 1, ""), err
    assert needle in lines[0] and "does not take" in lines[0]


def test_progress_off_a_terminal_is_a_line_every_interval(capsys):
    from wlps.cli import _progress

    now = [0.0]
    step, close = _progress(10, "wlps figure1", every_s=30.0, clock=lambda: now[0])
    step(2)
    now[0] = 29.0
    step(2)  # nothing yet: a short run stays quiet
    assert capsys.readouterr().err == ""
    now[0] = 31.0
    step(3)
    now[0] = 40.0
    step(3)
    close()
    assert capsys.readouterr().err.splitlines() == ["wlps figure1: 7/10 done (70 %) after 31 s"]
