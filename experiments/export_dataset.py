"""Export a ptejax demonstration dataset to LeRobotDataset v3.0 or ACT/ALOHA HDF5 (docs/interop.md).

    python experiments/export_dataset.py lerobot --data runs/demos_single --out runs/demos_single_lerobot
    python experiments/export_dataset.py aloha --data runs/demos_single --out runs/demos_single_hdf5 [--pad]

The output folder is built beside --out under a temporary name and renamed when complete.
"""
import argparse

from ptejax.util import cli
from ptejax.data.interop import aloha, lerobot, mp4


def parse(argv=None):
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("format", choices=["lerobot", "aloha"])
    p.add_argument("--data", required=True, help="ptejax dataset directory (with manifest.json)")
    p.add_argument("--out", required=True, help="destination folder (must not exist)")
    p.add_argument("--fps", type=cli.positive(), default=None, help="control rate, where the dataset records no ctrl_hz")
    g = p.add_argument_group("lerobot")
    g.add_argument("--task", default=lerobot.DEFAULT_TASK, help="the episodes' task string")
    g.add_argument("--vcodec", default=mp4.Codec.name, help="PyAV encoder, e.g. libx264, libsvtav1")
    g.add_argument("--pix-fmt", default=mp4.Codec.pix_fmt, help="yuv444p (full colour resolution) or yuv420p (plays in browsers)")
    g.add_argument("--crf", type=cli.integer(0, 63), default=mp4.Codec.crf, help="constant quality: 0 lossless (default), 18 ~40%% smaller and lossy")
    g = p.add_argument_group("aloha")
    g.add_argument("--pad", action="store_true",
                   help="pad episodes to one length (ACT's own loader stacks episodes)")
    g.add_argument("--compression", default=None, choices=[None, "gzip", "lzf"], help="of the image datasets")
    return p, p.parse_args(argv)


def main(argv=None):
    """Parse, convert, print a one-line summary (bad input: one line via parser.error)."""
    p, args = parse(argv)
    try:
        if args.format == "lerobot":
            codec = mp4.Codec(name=args.vcodec, pix_fmt=args.pix_fmt, crf=args.crf)
            info = lerobot.export(args.data, args.out, fps=args.fps, task=args.task, codec=codec, progress=True)
            print(f"{info['total_episodes']} episodes, {info['total_frames']} frames -> {args.out}")
        else:
            files = aloha.export(args.data, args.out, fps=args.fps, pad=args.pad, compression=args.compression,
                                 progress=True)
            print(f"{len(files)} episode files -> {args.out}")
    except (ValueError, OSError, ImportError) as e:  # bad input, missing or unreadable files
        p.error(str(e))


if __name__ == "__main__":
    main()
