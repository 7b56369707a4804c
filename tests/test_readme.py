"""The README's ten-line example runs and does what its comment says."""

import re
from pathlib import Path

import numpy as np


def test_readme_example(capsys):
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"## Ten lines\s+```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 12
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # our own documentation, not user input
    assert capsys.readouterr().out.startswith("True")  # in the goal at the end
    run, obstacle = namespace["run"], namespace["obstacle"]
    assert np.all(obstacle.value(run.x) > 0)  # never inside the obstacle
    assert run.qp_stats().failures == 0
