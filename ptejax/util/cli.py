"""Command-line entry points: bad input ends in one clear line, not a traceback.

Every script's `if __name__ == "__main__": cli.run(main)`. A ValueError (a bad flag value, a wrong
shape, a corrupt file: CheckpointError and DatasetError are ValueErrors), a missing file or a
refused configuration prints `<script>: error: <message>` on stderr and exits with status 2, as
argparse does for an unknown flag. Anything else is a bug and keeps its traceback.

The physics flags (add_physics_arguments) live here too: several scripts share them.
"""
from __future__ import annotations

import os
import sys


def run(main) -> None:
    """Call main(); turn expected input errors into one line and exit status 2."""
    try:
        main()
    except (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"{os.path.basename(sys.argv[0])}: error: {msg}", file=sys.stderr)
        sys.exit(2)


def count_arg(text: str) -> int | str | None:
    """Command-line form of EnvConfig.max_geom_pairs / max_contact_points: 'auto', 'all' or an int."""
    return {"auto": "auto", "all": None}[text] if text in ("auto", "all") else int(text)


def add_physics_arguments(parser) -> None:
    """The solver and contact-budget flags of the scripts that change the physics (physics_kwargs reads them)."""
    parser.add_argument("--iterations", type=int, default=None, help="solver iterations (default: the scene's 5)")
    parser.add_argument("--ls-iterations", type=int, default=None,
                        help="line-search iterations (default: the scene's 3)")
    parser.add_argument("--max-geom-pairs", type=count_arg, default="auto",
                        help="MJX broadphase: collide the k nearest contact pairs, 'all', or 'auto' (ptejax.sim.envconfig.BROADPHASE_PAIRS)")
    parser.add_argument("--max-contact-points", type=count_arg, default="auto",
                        help="MJX keeps the n deepest contacts: an int, 'all' (the scene's 64) or 'auto' (ptejax.sim.envconfig.CONTACT_POINTS)")


def physics_kwargs(args) -> dict:
    """The EnvConfig fields set by add_physics_arguments' flags."""
    return dict(solver_iterations=args.iterations, ls_iterations=args.ls_iterations,
                max_geom_pairs=args.max_geom_pairs, max_contact_points=args.max_contact_points)
