"""Every script's command line: each numeric flag declares its range, and a value outside it is refused by
argparse (exit 2, one line naming the flag) before anything compiles.

The parsers are walked in ONE subprocess (tests import the package, never a script by path): it runs each
script under runpy with ArgumentParser.parse_known_args patched to hand back the parser instead of parsing,
so main's body never runs; then it feeds every numeric flag NaN, inf, -1 and 0 and records what argparse did,
while a jax.monitoring listener counts compilations. The test compares each outcome with the flag's declared
range (its own membership rule, not the validator's), and docs/cli.md with the table of what it covered.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted(str(p.relative_to(ROOT)) for d in ("experiments", "tools", "benchmarks") for p in (ROOT / d).glob("*.py"))
SCRIPTS.append("ptejax/checks/distributed_check.py")
PROBES = ("nan", "inf", "-1", "0")
DOC = ROOT / "docs" / "cli.md"

WALK = r'''
import argparse, contextlib, io, json, os, runpy, sys
import jax
from ptejax.util import cli

compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, *a, **k: compiles.append(name) if "compile" in name else None)


class Captured(BaseException):
    """Raised by the patched parse_known_args: carries the parser (BaseException: cli.run lets it through)."""


original = argparse.ArgumentParser.parse_known_args
capturing = [True]


def capture(self, args=None, namespace=None):
    if capturing[0]:
        raise Captured(self)
    return original(self, args, namespace)


argparse.ArgumentParser.parse_known_args = capture


def numeric(a):
    return a.type in (int, float) or isinstance(a.type, (cli.Range, cli.Count, cli.Size))


def valid(a):
    """One token the action accepts (for required arguments besides the probed one)."""
    if a.choices is not None:
        return str(list(a.choices)[0])
    t = a.type
    if isinstance(t, cli.Range):
        if t.lo is not None and t.hi is not None:
            return str(t.lo if t.kind is int else (t.lo + t.hi) / 2)
        return str(t.lo + 1 if t.lo is not None else t.hi - 1 if t.hi is not None else 1)
    return "1" if t in (int, float) or isinstance(t, cli.Count) else "64x48" if isinstance(t, cli.Size) else "x"


def tokens(a, value):
    n = a.nargs if isinstance(a.nargs, int) else 1
    vals = [value] * n
    return vals if not a.option_strings else [f"{a.option_strings[-1]}={vals[0]}"] + vals[1:]


def parse(parser, argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            parser.parse_args(argv)
            return {"code": 0, "err": ""}
        except SystemExit as e:
            return {"code": e.code, "err": err.getvalue().strip().splitlines()[-1]}


def describe(a):
    t = a.type
    d = {"option": a.option_strings[-1] if a.option_strings else a.dest, "dest": a.dest, "nargs": a.nargs,
         "required": a.required or not a.option_strings, "help": a.help,
         "choices": None if a.choices is None else [str(c) for c in a.choices],
         "type": None if t is None else getattr(t, "__name__", repr(t)),
         "default": a.default if isinstance(a.default, (int, float, str, list, tuple, type(None))) else repr(a.default)}
    if isinstance(t, cli.Range):
        d["range"] = {"kind": t.kind.__name__, "lo": t.lo, "hi": t.hi, "lo_open": t.lo_open, "hi_open": t.hi_open}
    if hasattr(t, "allowed"):
        d["allowed"] = t.allowed()
    return d


dst, scripts = sys.argv[1], sys.argv[2:]
out = {}
for script in scripts:
    capturing[0] = True
    sys.argv = [script]
    try:
        runpy.run_path(script, run_name="__main__")
        out[script] = {"error": "never parsed its arguments"}
        continue
    except Captured as c:
        parser = c.args[0]
    except SystemExit as e:
        out[script] = {"error": f"exited ({e.code}) before parsing"}
        continue
    capturing[0] = False
    actions = [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]
    required = [a for a in actions if a.required or not a.option_strings]
    rows = []
    for a in actions:
        row = describe(a)
        if numeric(a):
            argv = lambda v: ([t for r in required for t in tokens(r, v if r is a else valid(r))]
                              + ([] if a in required else tokens(a, v)))
            row["probes"] = {v: parse(parser, argv(v)) for v in ("nan", "inf", "-1", "0")}
            row["base"] = parse(parser, argv(valid(a)))
            defaults = a.default if isinstance(a.default, (list, tuple)) else [a.default]
            try:
                [a.type(str(v)) for v in defaults if v is not None and (isinstance(a.type, cli.Size) or not isinstance(v, str))]
                row["default_ok"] = True
            except (argparse.ArgumentTypeError, ValueError, TypeError):
                row["default_ok"] = False
        rows.append(row)
    out[script] = {"prog": parser.prog, "actions": rows}
out["_compiles"] = compiles
with open(dst, "w") as f:
    json.dump(out, f)
'''


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """{script: {"actions": [...]}, "_compiles": [...]} from one subprocess walking every parser."""
    dst = tmp_path_factory.mktemp("cli") / "walk.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", WALK, str(dst), *SCRIPTS], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(dst.read_text())


def allowed_by(row: dict, text: str) -> bool:
    """Whether the flag's declared range admits the probe value (this test's own rule)."""
    if row["choices"] is not None:
        return text in row["choices"]
    if "range" not in row:  # cli.Count ('auto', 'all' or an integer >= 1) or cli.Size ('WxH')
        return text not in PROBES
    r, x = row["range"], float(text)
    if not math.isfinite(x):
        return False  # ints parse neither; floats are always finite
    lo_ok = r["lo"] is None or (x > r["lo"] if r["lo_open"] else x >= r["lo"])
    hi_ok = r["hi"] is None or (x < r["hi"] if r["hi_open"] else x <= r["hi"])
    return lo_ok and hi_ok


def numeric_rows(walk):
    return [(s, row) for s in SCRIPTS for row in walk[s]["actions"] if "probes" in row]


def test_every_script_parses_before_doing_anything(walk):
    broken = {s: walk[s]["error"] for s in SCRIPTS if "error" in walk[s]}
    assert not broken, broken
    assert walk["_compiles"] == [], "compiled while only parsing: " + ", ".join(walk["_compiles"][:5])


def test_every_numeric_flag_declares_its_range(walk):
    bare = [f"{s} {row['option']}" for s, row in numeric_rows(walk)
            if row["type"] in ("int", "float") and "range" not in row and row["choices"] is None]
    assert not bare, "numeric flags without a declared range (use ptejax.util.cli's types): " + ", ".join(bare)
    bad_default = [f"{s} {row['option']}={row['default']}" for s, row in numeric_rows(walk) if not row["default_ok"]]
    assert not bad_default, "defaults outside their own range: " + ", ".join(bad_default)


def allowed_text(row: dict) -> str:
    if row["choices"] is not None:
        return "one of " + ", ".join(row["choices"])
    return row.get("allowed", "undeclared")


def test_out_of_range_values_exit_2_naming_the_flag(walk):
    lines, wrong = [], []
    for s, row in numeric_rows(walk):
        if allowed_text(row) == "undeclared":
            continue  # test_every_numeric_flag_declares_its_range names it
        assert row["base"]["code"] == 0, f"{s}: the probe's required arguments do not parse: {row['base']}"
        for v, got in row["probes"].items():
            if allowed_by(row, v):
                if got["code"] != 0:
                    wrong.append(f"{s} {row['option']}={v}: refused but inside its range ({got['err']})")
            elif got["code"] != 2 or f"argument {row['option']}" not in got["err"].replace("/", " "):
                wrong.append(f"{s} {row['option']}={v}: {got}")
        outcome = " ".join(f"{v}:{'refused' if got['code'] else 'ok'}" for v, got in row["probes"].items())
        lines.append(f"  {s} {row['option']} ({allowed_text(row)}): {outcome}")
    print(f"\n{len(lines)} numeric flags of {len(SCRIPTS)} scripts, each fed {', '.join(PROBES)}:", *lines, sep="\n")
    assert not wrong, "\n".join(wrong)
    assert len(lines) >= 150  # the walk reached the scripts' flags


def table(walk) -> str:
    """docs/cli.md: every script and numeric flag the walk covered, with its allowed values."""
    lines = [TABLE_HEAD]
    lines += [f"| `{s}` | `{row['option']}` | {allowed_text(row)} |" for s, row in numeric_rows(walk)]
    none = [s for s in SCRIPTS if not any("probes" in row for row in walk[s]["actions"])]
    lines += ["", "Walked too, with no numeric flag: " + ", ".join(f"`{s}`" for s in none) + "."]
    return "\n".join(lines) + "\n"


TABLE_HEAD = """# Command-line ranges

Every numeric flag (and image size) of every script declares the values it allows (`ptejax/util/cli.py`'s argparse types);
anything else is refused by argparse with one line naming the flag and the range, exit status 2, before
the script does any work. `tests/test_cli.py` walks every parser, feeds each flag NaN, inf, -1 and 0, and
checks this table against the parsers (regenerate it with `PTEJAX_WRITE_DOCS=1 pytest tests/test_cli.py`).

Seeds are integers in [0, 2^31): JAX without x64 keeps a seed's low 32 bits, so a negative seed would
silently repeat the episodes of a large positive one (-1 those of 2^32 - 1), numpy's generators refuse
negative seeds, and scripts derive further seeds by adding offsets.

Checks between flags, and whether a policy or dataset fits the task named, come first in each script's
main (one line, exit 2), still before anything compiles.

| script | option | allowed |
|---|---|---|"""


def test_docs_table_lists_every_flag_covered(walk):
    want = table(walk)
    if os.environ.get("PTEJAX_WRITE_DOCS"):
        DOC.write_text(want)
    assert DOC.read_text() == want, "docs/cli.md is stale: PTEJAX_WRITE_DOCS=1 pytest tests/test_cli.py"


# --- the validators themselves, against values written out by hand ---

def test_ranges_parse_and_refuse_with_argparses_own_line():
    import argparse
    from ptejax.util import cli
    p = argparse.ArgumentParser(prog="x")
    p.add_argument("--dropout", type=cli.between(0, 1, hi_open=True))
    p.add_argument("--kl-weight", type=cli.nonneg())
    p.add_argument("--n", type=cli.int_at_least(1), nargs="+")
    p.add_argument("--seed", type=cli.seed())
    p.add_argument("--q", type=cli.unit_open())
    p.add_argument("--pairs", type=cli.count_arg)
    p.add_argument("--res", type=cli.Size(640, 480))
    a = p.parse_args(["--dropout", "0", "--kl-weight=0", "--n", "1", "7", "--seed", "2147483647", "--q", "0.5",
                      "--pairs", "all", "--res", "640x480"])
    assert (a.dropout, a.kl_weight, a.n, a.seed, a.q, a.pairs, a.res) == (0.0, 0.0, [1, 7], 2**31 - 1, 0.5, None, "640x480")
    assert p.parse_args(["--pairs", "auto"]).pairs == "auto" and p.parse_args(["--pairs", "3"]).pairs == 3
    refused = {("--dropout", "1"): "invalid float value: '1' (allowed: a finite number in [0, 1))",
               ("--dropout", "-0.1"): "(allowed: a finite number in [0, 1))",
               ("--kl-weight", "nan"): "argument --kl-weight: invalid float value: 'nan' (allowed: a finite number >= 0)",
               ("--kl-weight", "1e400"): "invalid float value: '1e400'",  # overflows to inf
               ("--kl-weight", "-inf"): "invalid float value: '-inf'",
               ("--n", "0"): "argument --n: invalid int value: '0' (allowed: an integer >= 1)",
               ("--n", "1.5"): "invalid int value: '1.5'",
               ("--seed", "-1"): "argument --seed: invalid int value: '-1' (allowed: an integer in [0, 2147483647])",
               ("--seed", "2147483648"): "invalid int value: '2147483648'",
               ("--q", "0"): "(allowed: a finite number in (0, 1))", ("--q", "1"): "in (0, 1)",
               ("--pairs", "0"): "argument --pairs: invalid count value: '0' (allowed: 'auto', 'all' or an integer >= 1)",
               ("--res", "641x480"): "argument --res: invalid size value: '641x480' (allowed: WxH, two integers >= 1, at most 640x480)",
               ("--res", "64x0"): "invalid size value: '64x0'", ("--res", "64"): "invalid size value: '64'"}
    for (flag, value), line in refused.items():
        with pytest.raises(SystemExit) as e:
            import contextlib, io
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                p.parse_args([f"{flag}={value}"])
        assert e.value.code == 2 and line in err.getvalue(), (flag, value, err.getvalue())


def test_each_parses_a_fixed_count_flag_value_by_value():
    from ptejax.util import cli
    types = (cli.one_of(["four", "single"]), cli.int_at_least(1), cli.seed())
    assert cli.each("--collect", ["single", "8", "0"], types) == ["single", 8, 0]
    for bad, line in ((["single", "0", "0"], "argument --collect: invalid int value: '0' (allowed: an integer >= 1)"),
                      (["one", "8", "0"], "argument --collect: invalid choice: 'one' (allowed: four, single)"),
                      (["four", "8", "-2"], "argument --collect: invalid int value: '-2'")):
        with pytest.raises(ValueError, match=line.replace("(", r"\(").replace(")", r"\)")):
            cli.each("--collect", bad, types)


def test_fit_refuses_a_policy_or_dataset_of_another_task():
    from ptejax.policies import act, fit
    single, four = act.preset("small", state_dim=8), act.preset("small", state_dim=26)
    fit.check_task(single, "single")
    fit.check_task(four, "four")
    fit.check_task(act.preset("small", state_dim=8, use_state=False), "four")  # images only: no state to fit
    with pytest.raises(ValueError, match=r"^p reads the state of 1 block \(state_dim 8\); task 'four' has 4 blocks \(state_dim 26\)$"):
        fit.check_task(single, "four", "p")
    with pytest.raises(ValueError, match="reads the state of 4 blocks"):
        fit.check_task(four, "single")
    manifest = {"keys": {"state": {"shape": [8]}, "action": {"shape": [26]}, "images": {"shape": [3, 48, 128, 3]}}}
    fit.check_dataset(manifest, "single")
    fit.check_data(single, manifest)
    with pytest.raises(ValueError, match="holds the state of 1 block; task 'four' has 4 blocks"):
        fit.check_dataset(manifest, "four")
    with pytest.raises(ValueError, match=r"reads the state of 4 blocks \(state_dim 26\); d holds \[8\]"):
        fit.check_data(four, manifest, data="d")
    with pytest.raises(ValueError, match="reads 32x24 images; the dataset holds 64x48"):
        fit.check_data(act.preset("small", state_dim=8, image_hw=(24, 32)), manifest)


# --- whole scripts, as a user runs them: exit 2, the flag named, nothing compiled ---

RUNS = {  # argv -> what the one error line must say
    ("experiments/train_act.py", "--data", "none", "--out", "none", "--dropout", "2"):
        "train_act.py: error: argument --dropout: invalid float value: '2' (allowed: a finite number in [0, 1))",
}
SLOW_RUNS = {
    ("experiments/sweep_f.py", "--seed=-1"): "sweep_f.py: error: argument --seed: invalid int value: '-1'",
    ("experiments/four_block.py", "--policy", "assets/policy"):  # a single-block policy for the four-block study
        "four_block.py: error: assets/policy reads the state of 1 block (state_dim 8); task 'four' has 4 blocks",
    ("experiments/train_act.py", "--data", "none", "--out", "none", "--kl-weight=-10"): "argument --kl-weight: invalid float value: '-10'",
    ("experiments/train_act.py", "--data", "none", "--out", "none", "--collect", "single", "0", "1"):
        "train_act.py: error: argument --collect: invalid int value: '0' (allowed: an integer >= 1)",
    ("experiments/four_block.py", "--policy", "assets/policy_four_state", "--expert-episodes=-3"): "argument --expert-episodes: invalid int value: '-3'",
    ("experiments/four_block.py", "--policy", "assets/policy_four_state", "--stall-s", "nan"): "argument --stall-s: invalid float value: 'nan'",
    ("experiments/four_block.py", "--policy", "assets/policy_four_state", "--batch", "0"): "argument --batch: invalid int value: '0'",
    ("experiments/four_block.py", "--policy", "assets/policy_four_state", "--episodes", "0"): "argument --episodes: invalid int value: '0'",
    ("experiments/collect_onpolicy.py", "--policy", "assets/policy", "--out", "none", "--tail=-1"): "argument --tail: invalid int value: '-1'",
    ("experiments/sweep_f.py", "--policy", "assets/policy", "--task", "four"): "sweep_f.py: error: assets/policy reads the state of 1 block",
}


def run_all(runs: dict) -> None:
    """Run the scripts side by side; each must exit 2 with its line and print no compilation."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_LOG_COMPILES="1", PYTHONPATH=str(ROOT))
    procs = {argv: subprocess.Popen([sys.executable, *argv], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True) for argv in runs}
    for argv, proc in procs.items():
        out = proc.communicate(timeout=300)[0]
        assert proc.returncode == 2 and runs[argv] in out, (argv, proc.returncode, out[-2000:])
        assert "Compiling" not in out and "XLA compilation" not in out, (argv, out[-2000:])


def test_a_script_refuses_before_compiling():
    run_all(RUNS)


@pytest.mark.slow
def test_the_reported_flags_and_misfit_policies_refuse_before_compiling():
    run_all(SLOW_RUNS)
