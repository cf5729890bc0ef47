"""Outcome agreement between sweep runs of the same seed: the same episodes, another batch, device or flag.

    python tools/outcome_agreement.py R/cam_s0_b100 R/cam_s0_b200 R/cam_s0_b400 --out R/agreement.csv

Every pair of the runs given (folders holding episodes.csv) is compared on its common episodes.
"""
import argparse
import csv
import itertools
from pathlib import Path

from ptejax.util import cli, io
from ptejax.closedloop import agreement


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="sweep_f output folders (episodes.csv inside)")
    p.add_argument("--out", default=None, help="write the pairs as CSV here")
    args = p.parse_args()
    if len(args.runs) < 2:
        p.error(f"{len(args.runs)} run given: expected two or more")
    rows = {r: list(csv.DictReader(open(Path(r) / "episodes.csv"))) for r in args.runs}
    out = []
    for a, b in itertools.combinations(args.runs, 2):
        res = {"a": Path(a).name, "b": Path(b).name, **agreement.agreement(rows[a], rows[b])}
        out.append(res)
        print(f"{res['a']} vs {res['b']}: {res['agree']}/{res['episodes']} agree ({100 * res['agree_frac']:.1f} %); "
              f"successes {res['success_a']} vs {res['success_b']}")
    if args.out:
        io.write_csv(args.out, out)


if __name__ == "__main__":
    cli.run(main)
