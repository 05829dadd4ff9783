"""The README's Python example runs as written (every ```python block, in order)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_blocks_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no python example"
    ns: dict = {}
    for code in blocks:
        exec(compile(code, str(README), "exec"), ns)  # noqa: S102 - our own README
    out = capsys.readouterr().out
    # the Algorithm 2 example chose among its three candidates on every iteration
    res = ns["result"]
    assert res.stop_reason == "max_iter"
    assert len(res.winners) == 20 and set(res.winners) <= {0, 1, 2}
    assert res.params.shape == (ns["models"][res.model_index].n_params,)
    assert "order" in out  # the select_model table was printed
