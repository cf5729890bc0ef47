"""The README's quickstart runs as written (with fewer control steps)."""
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def quickstart() -> str:
    """The README's Python block that starts with '# quickstart'."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    found = [b for b in blocks if b.startswith("# quickstart")]
    assert len(found) == 1, "the README must hold exactly one '# quickstart' block"
    return found[0]


def test_readme_starts_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    cmds = re.findall(r"```bash\n(.*?)```", text, re.S)[0].splitlines()
    assert cmds[0].startswith('pip install -e ".[test]" && python experiments/sweep_f.py')
    assert cmds[1].startswith("python -m pytest tests")
    assert (ROOT / "experiments" / "sweep_f.py").exists()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert cmds[1].split("#")[0].strip() == ci[-1].strip(), "CI must run the README's test command"


@pytest.mark.slow
def test_quickstart_runs(monkeypatch):
    code = quickstart()
    assert "steps = sys.cfg.max_steps" in code
    monkeypatch.chdir(ROOT)
    scope = {}
    exec(code.replace("steps = sys.cfg.max_steps", "steps = 40").replace("print(", "(lambda *a: None)("), scope)
    out = scope["out"]
    assert np.asarray(out["success"]).shape == (4,) and np.asarray(out["ensemble_ok"]).all()
