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
    assert "steps = world.cfg.max_steps" in code
    monkeypatch.chdir(ROOT)
    scope = {}
    exec(code.replace("steps = world.cfg.max_steps", "steps = 40").replace("print(", "(lambda *a: None)("), scope)
    out = scope["out"]
    assert np.asarray(out["success"]).shape == (4,) and np.asarray(out["ensemble_ok"]).all()


@pytest.mark.slow
def test_main_command_runs_and_writes_its_table(tmp_path):
    """The README's first command, cut to one f: it runs the shipped policy and writes its table."""
    import subprocess
    import sys
    res = subprocess.run([sys.executable, str(ROOT / "experiments" / "sweep_f.py"), "--f", "0", "--videos", "0",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-800:]
    rows = (tmp_path / "table.csv").read_text().splitlines()
    assert rows[0].startswith("variant,f,episodes") and len(rows) == 2 and rows[1].startswith("pte,0,2,")
    assert (tmp_path / "results.json").exists() and (tmp_path / "sweep.png").exists()
