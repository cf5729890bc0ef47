"""Faster demonstrations for retraining: uniform x r, or entropy-guided (after DemoSpeedup), as a new dataset.

    python experiments/downsample_demos.py --data runs/demos640 --rate 2 --out runs/demos640_x2
    python experiments/downsample_demos.py --data runs/demos640 --entropy --proxy assets/policy \
        --precise-rate 1 --casual-rate 3 --quantile 0.3 --out runs/demos640_ent

Uniform: every r-th frame, one faster episode per start frame 0..r-1 (so the frames are kept in
number), actions relabelled to the command that ends each span (ptejax/data/downsample.py says why).
Entropy-guided: the proxy policy's per-frame spread (ptejax/studies/entropy.py) over z ~ N(0, I) samples
and the chunks that predict each frame; frames below the dataset's `--quantile` are precise (kept
at --precise-rate, widened by --pad frames), the rest casual (--casual-rate). Writes the dataset
(ptejax.data.datasets format, its manifest records the transform) and OUT/../NAME_entropy.csv with the
per-frame spreads.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from ptejax.util import cli, cpu, io
from ptejax.data import datasets, downsample
from ptejax.policies import fit, saved
from ptejax.studies import entropy


def entropy_masks(ds, proxy: str, samples: int, quantile: float, pad: int, seed: int):
    """Per-episode precise masks, and the per-frame spreads (rows for a CSV)."""
    fit.check_data(fit.saved_config(proxy), ds.manifest, proxy, "--data")
    params, cfg, norm = saved.load(proxy)
    t_max = int(ds.lengths.max())
    key = jax.random.PRNGKey(seed)
    spreads, rows = [], []
    for i, (arrays, _) in enumerate(downsample.episodes_of(ds)):
        n = len(arrays["pose"])
        obs = {k: np.concatenate([v, np.repeat(v[-1:], t_max - n, 0)]) for k, v in entropy.histories(arrays).items()}
        chunks = np.asarray(entropy.chunk_samples(params, cfg, norm, obs, key, samples))[:n]  # one compile: padded
        s = entropy.spread(chunks)
        spreads.append(s)
        rows += [{"episode": i, "frame": t, "spread": float(s["spread"][t]), "z_spread": float(s["z_spread"][t])}
                 for t in range(n)]
    threshold = float(np.quantile(np.concatenate([s["spread"] for s in spreads]), quantile))
    return [entropy.precise(s["spread"], threshold, pad) for s in spreads], threshold, rows


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="the normal-speed dataset")
    p.add_argument("--out", required=True)
    p.add_argument("--rate", type=cli.int_at_least(1), default=None, help="uniform: keep every r-th frame")
    p.add_argument("--entropy", action="store_true", help="entropy-guided rates (needs --proxy)")
    p.add_argument("--proxy", default=None, help="proxy ACT policy trained on --data (DemoSpeedup's entropy estimator)")
    p.add_argument("--samples", type=cli.int_at_least(1), default=8, help="z ~ N(0, I) samples per frame")
    p.add_argument("--quantile", type=cli.unit_open(), default=0.3, help="fraction of frames called precise (lowest spread)")
    p.add_argument("--pad", type=cli.int_at_least(0), default=2, help="frames each precise frame widens its segment by, either side")
    p.add_argument("--precise-rate", type=cli.int_at_least(1), default=1)
    p.add_argument("--casual-rate", type=cli.int_at_least(1), default=3)
    p.add_argument("--one-start", action="store_true", help="only start frame 0 (default: one episode per start)")
    p.add_argument("--seed", type=cli.seed(), default=0)
    args = p.parse_args()
    if (args.rate is None) == (not args.entropy):
        p.error("give exactly one of --rate R and --entropy")
    if args.rate is not None and args.rate < 1:
        p.error(f"--rate {args.rate}: must be >= 1")
    if args.entropy and not (args.proxy and Path(args.proxy).exists()):
        p.error(f"--entropy needs --proxy POLICY (a file or folder), got {args.proxy!r}")
    if not 0 < args.quantile < 1 or min(args.precise_rate, args.casual_rate, args.samples) < 1 or args.pad < 0:
        p.error("need 0 < --quantile < 1, rates and --samples >= 1, --pad >= 0")
    try:
        ds = datasets.load(args.data)
    except (FileNotFoundError, datasets.DatasetError) as e:
        p.error(f"--data: {e}")
    t0 = time.time()
    config = {"source": args.data, "source_fingerprint": ds.fingerprint, "source_config": ds.manifest["config"],
              "downsample": vars(args)}
    if args.rate is not None:
        rates_of = lambda i, a: downsample.uniform_rates(len(a["action"]), args.rate)
        top = args.rate
    else:
        masks, threshold, rows = entropy_masks(ds, args.proxy, args.samples, args.quantile, args.pad, args.seed)
        rates_of = lambda i, a: downsample.mask_rates(masks[i], args.precise_rate, args.casual_rate)
        top = max(args.precise_rate, args.casual_rate)
        config["threshold_m"] = threshold
        io.write_csv(Path(args.out).parent / f"{Path(args.out).name}_entropy.csv", rows)
        z = np.array([r["z_spread"] for r in rows])
        print(f"spread threshold (quantile {args.quantile}): {1000 * threshold:.2f} mm; z-sample spread: median "
              f"{1000 * np.median(z):.3f} mm, max {1000 * z.max():.3f} mm; precise frames "
              f"{np.mean(np.concatenate(masks)):.1%}")
    starts = (0,) if args.one_start else tuple(range(top))
    padded, lengths, seeds = downsample.transform(ds, rates_of, starts)
    manifest = downsample.write(args.out, padded, lengths, seeds, config)
    print(f"{ds.lengths.size} episodes, {ds.lengths.sum()} steps -> {len(lengths)} episodes, {manifest['n_steps']} "
          f"steps (mean length {ds.lengths.mean():.0f} -> {lengths.mean():.0f}) in {time.time() - t0:.0f} s -> {args.out}")


if __name__ == "__main__":
    main()
