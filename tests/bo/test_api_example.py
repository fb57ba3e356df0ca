"""The example of docs/api.md ("## BO engine") runs as written."""

import contextlib
import io
import re
from pathlib import Path

import numpy as np

DOC = Path(__file__).resolve().parents[2] / "docs" / "api.md"


def _bo_example() -> str:
    text = DOC.read_text()
    section = text.split("## BO engine", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks, "docs/api.md has no python example under '## BO engine'"
    return blocks[0]


def test_api_example_runs_and_finds_the_bump() -> None:
    ns: dict[str, object] = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(_bo_example(), str(DOC), "exec"), ns)
    run = ns["run"]
    res = run.result  # type: ignore[attr-defined]
    assert len(res.final_scores) == 3
    assert str(res.final_mean) in out.getvalue()
    x, y = res.best_params["x"], res.best_params["y"]
    assert np.exp(-((x - 0.5) ** 2) - (y - 3.0) ** 2) > 0.6  # near the optimum (p = 1 at (0.5, 3))
