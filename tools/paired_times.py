"""Speed-ups on the same resets: episode times of one row against another's where both succeed.

    python tools/paired_times.py RUN_EXPERT/episodes.csv:expert RUN_F0/episodes.csv:0 RUN_PTE/episodes.csv:10

Each argument is an episodes.csv (four_block.py, sweep_f.py) and the value of its `f` column to take
("expert" for four_block.py's demonstrator rows); the first is the reference. Episodes are matched by
their `episode` index, so every file must come from the same evaluation seed (the same resets). For each
later row: its success over its episodes, the episodes both it and the reference succeed, the mean time of
each over those, and the ratio reference / row (> 1: the row is faster). With --out, the rows as JSON.
"""

import argparse
import csv
import sys

import numpy as np

from ptejax.util import io
from ptejax.closedloop import agreement


def read(spec: str) -> dict[int, float]:
    """agreement.success_times of FILE:F, or one line naming what is wrong."""
    path, sep, f = spec.rpartition(":")
    if not sep or not path:
        sys.exit(f"paired_times.py: error: {spec!r}: expected FILE:F (an episodes.csv and its f, or 'expert')")
    try:
        with open(path, newline="") as fh:
            times = agreement.success_times(list(csv.DictReader(fh)), f)
    except (OSError, KeyError, ValueError) as e:
        sys.exit(f"paired_times.py: error: {path}: cannot read its f, episode, success and success_time columns ({e})")
    if not times:
        sys.exit(f"paired_times.py: error: {path} has no rows with f = {f}")
    return times


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="FILE:F, the reference first")
    p.add_argument("--out", default=None, help="JSON path for the rows")
    args = p.parse_args(argv)
    if len(args.runs) < 2:
        p.error("give the reference and at least one row")
    ref = read(args.runs[0])
    rows = [{"row": spec, **agreement.paired_speedup(ref, read(spec))} for spec in args.runs[1:]]
    print(f"reference {args.runs[0]}: {np.mean(np.isfinite(list(ref.values()))):.1%} of {len(ref)}")
    for r in rows:
        print(f"{r['row']}: {r['success']:.1%} of {r['episodes']}; both succeed {r['both_succeed']}: "
              f"{r['ref_time_s']:.2f} s against {r['row_time_s']:.2f} s, {r['speedup']:.2f}x")
    if args.out:
        io.write_json(args.out, {"reference": args.runs[0], "rows": rows})


if __name__ == "__main__":
    main()
