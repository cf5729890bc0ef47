"""The README: its two commands, its quickstart runs as written (with fewer control steps), and every success
figure it quotes for a shipped asset is the one that asset's README gives."""
import csv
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


FIGURE = re.compile(r"\d+(?:\.\d+)? % \[\d+(?:\.\d+)?, \d+(?:\.\d+)?\]")  # a success rate with its 95 % interval
ASSET = re.compile(r"assets/(\w+)")


def quoted_figures(text: str) -> list[tuple[str, set]]:
    """(figure, assets named beside it) for every success figure of a markdown text, code blocks left out: beside
    means in the same paragraph, or for a table row in the row itself, else in its table's header row."""
    text = re.sub(r"```.*?```", "", text, flags=re.S).replace("**", "")
    out = []
    for block in re.split(r"\n\s*\n", text):
        lines = block.strip().splitlines()
        if lines and lines[0].startswith("|"):
            header = set(ASSET.findall(lines[0]))
            out += [(fig, set(ASSET.findall(row)) or header) for row in lines for fig in FIGURE.findall(row)]
        else:
            prose = " ".join(block.split())  # a figure may wrap across lines
            out += [(fig, set(ASSET.findall(prose))) for fig in FIGURE.findall(prose)]
    return out


def disagreements(readme: str, asset_readme) -> list[str]:
    """The README's figures that name no single asset, or that the asset's README (asset_readme(name)) lacks."""
    bad = []
    for fig, assets in quoted_figures(readme):
        if len(assets) != 1:
            bad.append(f"{fig}: names {sorted(assets) or 'no asset'} beside it; name exactly one")
        elif fig not in " ".join(asset_readme(next(iter(assets))).replace("**", "").split()):
            bad.append(f"{fig}: not in assets/{next(iter(assets))}/README.md")
    return bad


def asset_readme(name: str) -> str:
    path = ROOT / "assets" / name / "README.md"
    assert path.exists(), f"the README quotes a figure for assets/{name}, which has no README.md"
    return path.read_text()


def test_readme_figures_are_the_assets_own():
    readme = (ROOT / "README.md").read_text()
    assert len(quoted_figures(readme)) >= 10  # Table 1 and the f = 0 figures are checked, not skipped
    assert disagreements(readme, asset_readme) == []


def test_a_planted_figure_is_caught():
    """The check itself: a changed figure, a figure moved away from its asset, a figure beside two assets."""
    readme = (ROOT / "README.md").read_text()
    assert "92.8 % [90.5, 94.6]" in readme and "| 0 | 7.30 s, 89.0 % [85.6, 91.7]" in readme
    assert disagreements(readme.replace("92.8 % [90.5, 94.6]", "92.9 % [90.5, 94.6]"), asset_readme)
    assert disagreements(readme.replace("| 0 | 7.30 s, 89.0 % [85.6, 91.7]", "| 0 | 7.30 s, 89.1 % [85.6, 91.7]"), asset_readme)
    assert disagreements("A figure alone: 92.8 % [90.5, 94.6].", asset_readme)
    assert disagreements("`assets/policy` and `assets/policy_camera`: 92.8 % [90.5, 94.6].", asset_readme)
    assert disagreements("`assets/policy_camera`: 92.8 % [90.5, 94.6].", asset_readme) == []


def table1_mismatches(readme: str) -> list[str]:
    """Table 1's success figures and times that its raw folder's pooled table.csv (named under '## Table 1') does not give."""
    section = readme[readme.index("## Table 1"):]
    section = section[:section.index("\n## ")]
    raw = re.search(r"Raw: `(results/[^`]+?)/?`", section).group(1)
    rows = {r.split("|")[1].strip(): r for r in section.splitlines() if re.match(r"\| \d+ \|", r)}
    bad = []
    for rec in csv.DictReader((ROOT / raw / "table.csv").open()):
        pct = lambda k: f"{100 * float(rec[k]):.1f}"
        fig = f"{pct('success')} % [{pct('success_lo')}, {pct('success_hi')}], {pct('placed')} %"
        time = f"{float(rec['time_success_s']):.2f} s" if rec["time_success_s"] else "—"
        cells = rows.get(rec["f"], "").split("|")
        cell, t_all = (cells[2], cells[4]) if len(cells) > 4 else ("", "")
        if not cell.strip() == f"{time}, {fig}" or t_all.strip() != f"{float(rec['time_all_s']):.2f} s":
            bad.append(f"f = {rec['f']}: {raw}/table.csv gives {time}, {fig}; the README {cell.strip()!r}, {t_all.strip()!r}")
    if len(rows) != sum(1 for _ in csv.DictReader((ROOT / raw / "table.csv").open())):
        bad.append(f"the README's Table 1 has {len(rows)} rows, {raw}/table.csv another number")
    return bad


def test_table1_is_its_raw_table():
    readme = (ROOT / "README.md").read_text()
    assert table1_mismatches(readme) == []
    assert table1_mismatches(readme.replace("| 10 | 3.64 s, 94.2 % [91.5, 96.1]", "| 10 | 3.64 s, 94.3 % [91.5, 96.1]"))
    assert table1_mismatches(readme.replace("1.52 s, 54.5 % [49.6, 59.3]", "1.50 s, 54.5 % [49.6, 59.3]"))
    assert table1_mismatches(readme.replace("| 4.30 s |", "| 4.31 s |"))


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
