"""Import a LeRobotDataset v3.x or a folder of ACT/ALOHA episode_<i>.hdf5 files as a ptejax dataset.

    python experiments/import_dataset.py lerobot --src DIR --out runs/imported
    python experiments/import_dataset.py aloha --src DIR --source-fps 20 --out runs/imported \
        [--camera head_l=cam_high ...] [--state-only]

The result trains with experiments/train_act.py --data runs/imported (add --no-state when the source
had no privileged state). Data that does not fit (another action size, missing cameras, another
frame rate, missing features) is refused with one line saying what, never guessed at.
"""
import argparse

from ptejax.util import cli
from ptejax.sim import env
from ptejax.data.interop import aloha, layout, lerobot


def parse(argv=None):
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("format", choices=["lerobot", "aloha"])
    p.add_argument("--src", required=True, help="LeRobot dataset root, or the folder of episode_<i>.hdf5")
    p.add_argument("--out", required=True, help="ptejax dataset directory to create (must not exist)")
    p.add_argument("--fps", type=cli.positive(), default=env.EnvConfig().ctrl_hz,
                   help="the control rate the data must have (default: the env's)")
    p.add_argument("--source-fps", type=cli.positive(), default=None,
                   help="aloha: the files' frame rate, where they record none (ACT's files do not)")
    p.add_argument("--camera", action="append", default=[], metavar="EYE=NAME",
                   help=f"source camera for one of our eyes {list(layout.EYES)} (repeatable)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--images", dest="images", action="store_true", default=None)
    g.add_argument("--state-only", dest="images", action="store_false", help="leave the cameras out")
    return p, p.parse_args(argv)


def main(argv=None):
    """Parse, convert, print a one-line summary (bad input: one line via parser.error)."""
    p, args = parse(argv)
    try:
        cams = layout.parse_camera_map(args.camera)
        if args.format == "lerobot":
            m = lerobot.import_(args.src, args.out, fps=args.fps, images=args.images, camera_map=cams,
                                progress=True)
        else:
            m = aloha.import_(args.src, args.out, fps=args.fps, source_fps=args.source_fps, images=args.images,
                              camera_map=cams, progress=True)
    except (ValueError, OSError, ImportError) as e:  # bad input, missing or unreadable files
        p.error(str(e))
    print(f"{m['n_episodes']} episodes, {m['n_steps']} steps, keys {sorted(m['keys'])} -> {args.out}")


if __name__ == "__main__":
    main()
