"""Merge demonstration datasets into one (ptejax/data/merge.py): shards in order, one normalisation.

    python experiments/merge_datasets.py runs/demos_a runs/demos_b --out runs/demos_ab

Prints each source's episode range in the merged dataset (what `train_act.py --replicas K --vary
episodes=FIRST:END,...` takes to train one replica on each source).
"""
import argparse
import sys

from ptejax.data import datasets, merge


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", help="dataset folders (each with manifest.json), in order")
    p.add_argument("--out", required=True, help="the merged dataset's folder (must not hold a dataset)")
    args = p.parse_args(argv)
    try:
        m = merge.merge(args.sources, args.out)
    except (OSError, ValueError) as e:  # DatasetError is a ValueError
        print(f"merge_datasets.py: {e}", file=sys.stderr)
        return 1
    for part in m["config"]["merged"]:
        print(f"{part['source']}: episodes {part['episodes'][0]}:{part['episodes'][1]}")
    print(f"wrote {args.out}: {m['n_episodes']} episodes, {m['n_steps']} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
