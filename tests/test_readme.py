"""The README's Python example runs as written (every ```python block, in order)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_blocks_run(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the examples write their files (cartpole.json) here
    # a block after the line <!-- no-test --> is not run (tests/test_doc_examples.py lists them)
    blocks = [code for before, code in
              re.findall(r"([^\n]*)\n```python\n(.*?)```", "\n" + README.read_text(), flags=re.S)
              if before.strip() != "<!-- no-test -->"]
    assert blocks, "the README has no python example"
    ns: dict = {}
    for code in blocks:
        exec(compile(code, str(README), "exec"), ns)  # noqa: S102 - our own README
    out = capsys.readouterr().out
    # the table of the first example scores each order by eq. 12 on n Q / sum Q and marks the argmax
    import math

    t, Q = ns["table"], ns["Q"]
    n = Q.size
    want = [f.llf * n / Q.sum() - 0.5 * m * math.log(n) for f, m in zip(t.fits, t.n_params)]
    np.testing.assert_allclose(t.scores, want, rtol=1e-12)
    lines = out.splitlines()
    head = next(k for k, line in enumerate(lines) if "model" in line and "score" in line)
    assert t.best == int(np.argmax(want)) and "<- best" in lines[head + 1 + t.best]
    # the ten lines: CartPole trained to >= 475 at its default budget, saved, loaded, evaluated
    # (the loaded agent's evaluation is the one printed; tests/test_agent.py reloads in a fresh
    # process)
    assert ns["score"] >= 475 and (tmp_path / "cartpole.json").is_file()
    assert f"{ns['agent'].model_name_} {ns['score']}" in out
    # the last example chooses every 10 iterations by the IC summed over the 10 batches since
    # the last choice (it keeps its first model until then), and ends on its last choice
    res = ns["result"]
    assert res.stop_reason == "max_iter" and len(res.winners) == 20

    first, second = (int(np.argmax(res.scores[a:a + 10].sum(axis=0))) for a in (0, 10))
    assert list(res.winners) == [0] * 9 + [first] * 10 + [second]
    assert res.model_index == second and res.params.shape == (ns["models"][second].n_params,)
    assert "order" in out  # the select_model table was printed
