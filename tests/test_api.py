"""The public API: every exported name resolves, and importing wlps has no heavy or global effect."""

import importlib
import json
import os
import subprocess
import sys

import pytest

import wlps

HEAVY = ("scipy", "matplotlib", "numba", "joblib")
PACKAGES = ("wlps", "wlps.search", "wlps.estimation", "wlps.selection")


def _fresh_import(code: str) -> dict:
    """Run ``code`` in a new interpreter; return which heavy modules it imported and the
    matplotlib backend setting it left behind."""
    probe = (
        "import json, sys\n" + code + "\n"
        f"print(json.dumps({{'loaded': [m for m in {HEAVY!r} if m in sys.modules]}}))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("package", PACKAGES)
def test_import_loads_no_heavy_dependency(package):
    assert _fresh_import(f"import {package}")["loaded"] == []


def test_cli_import_loads_no_heavy_dependency():
    # what `wlps --help` pays for
    assert _fresh_import("import wlps.cli; wlps.cli.build_parser()")["loaded"] == []


@pytest.mark.parametrize("module", ["wlps", "wlps.cli", "wlps.__main__"])
def test_import_changes_neither_the_environment_nor_the_import_system(module):
    code = (f"import os\nfinders, env = list(sys.meta_path), dict(os.environ)\nimport {module}\n"
            "assert sys.meta_path == finders, 'the import added a finder'\n"
            "assert dict(os.environ) == env, 'the import wrote the environment'\n")
    _fresh_import(code)


def test_the_command_limits_blas_before_numpy_loads_and_an_explicit_setting_wins():
    # the wlps command (console script / python -m wlps), not an import, sets the variable
    code = ("import os\nfrom wlps.__main__ import main\n"
            "loaded_before = 'numpy' in sys.modules\n"
            "main(['bench', 'figure1', '--repeats', '0'])\n"
            "print(json.dumps([loaded_before, os.environ.get('OPENBLAS_NUM_THREADS')]))\n")
    for preset, want in ((None, "1"), ("3", "3")):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
        if preset is not None:
            env["OPENBLAS_NUM_THREADS"] = preset
        out = subprocess.run([sys.executable, "-c", "import json, sys\n" + code], capture_output=True,
                             text=True, env=env, check=True)
        assert json.loads(out.stdout.strip().splitlines()[-1]) == [False, want]


def test_the_console_script_runs_the_exit_handlers_flushes_and_keeps_the_exit_code():
    # wlps.__main__.run skips only the interpreter's teardown (os._exit after atexit)
    code = ("import atexit\natexit.register(lambda: print('handler ran'))\n"
            "sys.argv = ['wlps', 'bench', 'figure1', '--repeats', '0']\n"
            "print('buffered', end='')\nfrom wlps.__main__ import run\nrun()\nprint('not reached')\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout a buffered pipe
    out = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True, text=True, env=env)
    assert out.returncode == 2 and out.stdout == "bufferedhandler ran\n"
    assert out.stderr == "wlps bench: error: repeats must be an integer >= 1; got 0.\n"


def test_plotting_import_sets_no_backend():
    code = ("import matplotlib\n"
            "before = matplotlib.rcParams._get_backend_or_none()\n"
            "import wlps.plotting\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'plotting imported pyplot'\n"
            "assert matplotlib.rcParams._get_backend_or_none() == before, 'plotting chose a backend'\n")
    _fresh_import(code)


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_resolves(package):
    mod = importlib.import_module(package)
    assert len(mod.__all__) == len(set(mod.__all__)), "duplicate names in __all__"
    missing = []
    for name in mod.__all__:
        try:
            getattr(mod, name)
        except (AttributeError, ImportError) as e:
            missing.append(f"{name}: {e}")
    assert not missing, missing
    assert set(mod.__all__) <= set(dir(mod))


@pytest.mark.parametrize("package", PACKAGES)
def test_no_exported_name_is_shadowed_by_a_submodule(package):
    """Importing submodule ``pkg.x`` binds ``x`` on the package, so a lazily exported ``x`` from
    elsewhere would silently become the module once anything imports ``pkg.x``."""
    import pkgutil

    mod = importlib.import_module(package)
    subs = {m.name for m in pkgutil.iter_modules(mod.__path__)}
    assert not (set(mod.__all__) & subs), set(mod.__all__) & subs


def test_paper_methods_at_top_level():
    from wlps import (EMPS, WLPS, LQGEnv, LQGTask, ProximalWLPS, SelectingWLPS,  # noqa: F401
                      compare_chains, select_model)
    from wlps.search.wlps import WLPS as WLPS_

    assert WLPS is WLPS_


def test_private_helpers_stay_private():
    public = set(wlps.__all__)
    assert not any(n.startswith("_") and n != "__version__" for n in public)
    for name in ("attach", "check", "Interval", "run_chunk", "trial_noise"):
        assert name not in public


def test_unknown_attribute_raises_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        wlps.nosuch  # noqa: B018
    # the fallback of `from package import submodule` still works
    from wlps.search import batched  # noqa: F401


def test_batched_run_leaves_numba_threads_alone():
    # the kernel runs on the caller's threads; numba's process-wide thread count is never set
    numba = pytest.importorskip("numba")
    from wlps.envs.lqg import LQGTask
    from wlps.search.batched import ChainSpec, run_lqg_chains

    before = numba.get_num_threads()
    run_lqg_chains(LQGTask(), [ChainSpec((0.0, -0.5), (1,))], trials=3, n_iter=2, n_samples=20,
                   n_threads=1)
    assert numba.get_num_threads() == before


def test_figure1_path_imports_no_scipy_submodule_matplotlib_or_joblib():
    # the fixed cost of every `wlps figure1`: scipy.optimize/linalg/stats were 0.35 s of it,
    # matplotlib is imported by the plot helper process, joblib only for parallel backends
    code = ("import wlps.experiments.figure1, wlps.experiments.runner, wlps.store\n"
            "heavy = [m for m in ('scipy.optimize', 'scipy.linalg', 'scipy.stats', 'matplotlib',"
            " 'joblib') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    _fresh_import(code)
