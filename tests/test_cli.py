"""The command line: outputs and one-line typed errors with exit code 2."""

import json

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
