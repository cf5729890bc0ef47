"""Command-line entry points: bad input ends in one clear line, not a traceback.

Every script's `if __name__ == "__main__": cli.run(main)`. A ValueError (a bad flag value, a wrong
shape, a corrupt file: CheckpointError and DatasetError are ValueErrors), a missing file or a
refused configuration prints `<script>: error: <message>` on stderr and exits with status 2, as
argparse does for an unknown flag. Anything else is a bug and keeps its traceback.

Numeric flags declare their range with a `type=` from here (finite(), nonneg(), positive(), unit_open(),
unit_closed(), between(), int_at_least(), seed(), ...): a value outside it is refused by argparse itself,
`argument --x: invalid float value: 'nan' (allowed: a finite number >= 0)`, exit status 2, before main's body
runs and long before anything compiles. tests/test_cli.py walks every script's parser; docs/cli.md lists them.

The physics flags (add_physics_arguments) live here too: several scripts share them.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

# Seeds are integers in [0, 2**31): JAX (without x64) keeps a seed's low 32 bits, so -1 and 2**32 - 1, or 2**32
# and 0, would silently be the same episodes; numpy's generators refuse negative seeds; and the scripts derive
# further seeds by adding offsets (seed + episode), which stays inside 32 bits from below 2**31.
SEED_LIMIT = 2**31


def run(main) -> None:
    """Call main(); turn expected input errors into one line and exit status 2."""
    try:
        main()
    except (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"{os.path.basename(sys.argv[0])}: error: {msg}", file=sys.stderr)
        sys.exit(2)


@dataclasses.dataclass(frozen=True)
class Range:
    """An argparse `type=`: a number of `kind` (int or float) in [lo, hi] (open where said; None: unbounded).

    Floats are always finite. A value outside the range is an argparse.ArgumentTypeError, which argparse
    reports as `argument --x: invalid <kind> value: '<text>' (allowed: <range>)` with exit status 2."""

    kind: type = float
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __post_init__(self):
        if self.kind not in (int, float):
            raise ValueError(f"kind={self.kind!r}: allowed int or float")

    @property
    def __name__(self) -> str:  # argparse names the type by it in its messages
        return self.kind.__name__

    def allowed(self) -> str:
        """The range in words, e.g. 'a finite number in [0, 1)' or 'an integer >= 1'."""
        what = "an integer" if self.kind is int else "a finite number"
        fmt = lambda v: str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(v)
        if self.lo is not None and self.hi is not None:
            return f"{what} in {'(' if self.lo_open else '['}{fmt(self.lo)}, {fmt(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{what} {'>' if self.lo_open else '>='} {fmt(self.lo)}"
        if self.hi is not None:
            return f"{what} {'<' if self.hi_open else '<='} {fmt(self.hi)}"
        return what

    def contains(self, x) -> bool:
        """Whether the parsed number x is in the range."""
        if self.kind is float and not math.isfinite(x):
            return False
        above = self.lo is None or (x > self.lo if self.lo_open else x >= self.lo)
        below = self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)
        return above and below

    def __call__(self, text: str):
        """Parse text; refuse (argparse.ArgumentTypeError) a non-number or a number outside the range."""
        try:
            x = self.kind(text)
        except (TypeError, ValueError, OverflowError):
            x = None
        if x is None or not self.contains(x):
            raise argparse.ArgumentTypeError(
                f"invalid {self.kind.__name__} value: {text!r} (allowed: {self.allowed()})")
        return x


def finite() -> Range:
    """Any finite number."""
    return Range(float)


def nonneg() -> Range:
    """A finite number >= 0."""
    return Range(float, lo=0)


def positive() -> Range:
    """A finite number > 0."""
    return Range(float, lo=0, lo_open=True)


def between(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> Range:
    """A finite number in [lo, hi], open at either end where said."""
    return Range(float, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)


def unit_open() -> Range:
    """A fraction strictly inside (0, 1)."""
    return between(0, 1, lo_open=True, hi_open=True)


def unit_closed() -> Range:
    """A fraction in [0, 1]."""
    return between(0, 1)


def integer(lo: int | None = None, hi: int | None = None) -> Range:
    """An integer in [lo, hi] (None: unbounded)."""
    return Range(int, lo=lo, hi=hi)


def int_at_least(n: int) -> Range:
    """An integer >= n."""
    return Range(int, lo=n)


def seed() -> Range:
    """A random seed: an integer in [0, SEED_LIMIT) (why: SEED_LIMIT)."""
    return Range(int, lo=0, hi=SEED_LIMIT - 1)


def each(flag: str, texts, types) -> list:
    """An nargs=N flag's values parsed one type each (e.g. TASK EPISODES SEED); ValueError naming the flag."""
    out = []
    for text, t in zip(texts, types, strict=True):
        try:
            out.append(t(text))
        except argparse.ArgumentTypeError as e:
            raise ValueError(f"argument {flag}: {e}") from None
    return out


def one_of(choices):
    """An argparse `type=` for a value in `choices` where `choices=` cannot be used (inside each())."""
    def parse(text: str) -> str:
        if text not in choices:
            raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (allowed: {', '.join(map(str, choices))})")
        return text
    return parse


@dataclasses.dataclass(frozen=True)
class Size:
    """An argparse `type=` for an image size 'WxH' (positive ints, each at most max_w, max_h); returns the text."""

    max_w: int | None = None
    max_h: int | None = None
    __name__ = "size"

    def allowed(self) -> str:
        """The values in words."""
        most = f", at most {self.max_w}x{self.max_h}" if self.max_w else ""
        return f"WxH, two integers >= 1{most}"

    def __call__(self, text: str) -> str:
        """Check text; refuse anything else (argparse.ArgumentTypeError)."""
        w, sep, h = text.lower().partition("x")
        ok = sep and w.isdigit() and h.isdigit() and int(w) >= 1 and int(h) >= 1
        if not ok or (self.max_w and (int(w) > self.max_w or int(h) > self.max_h)):
            raise argparse.ArgumentTypeError(f"invalid size value: {text!r} (allowed: {self.allowed()})")
        return text


@dataclasses.dataclass(frozen=True)
class Count:
    """Command-line form of EnvConfig.max_geom_pairs / max_contact_points: 'auto', 'all' (None) or an int >= 1."""

    __name__ = "count"

    def allowed(self) -> str:
        """The values in words."""
        return "'auto', 'all' or an integer >= 1"

    def __call__(self, text: str) -> int | str | None:
        """Parse text; refuse anything else (argparse.ArgumentTypeError)."""
        if text in ("auto", "all"):
            return {"auto": "auto", "all": None}[text]
        try:
            return int_at_least(1)(text)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"invalid count value: {text!r} (allowed: {self.allowed()})") from None


count_arg = Count()


def add_physics_arguments(parser) -> None:
    """The solver and contact-budget flags of the scripts that change the physics (physics_kwargs reads them)."""
    parser.add_argument("--iterations", type=int_at_least(1), default=None, help="solver iterations (default: the scene's 5)")
    parser.add_argument("--ls-iterations", type=int_at_least(1), default=None,
                        help="line-search iterations (default: the scene's 3)")
    parser.add_argument("--max-geom-pairs", type=count_arg, default="auto",
                        help="MJX broadphase: collide the k nearest contact pairs, 'all', or 'auto' (the task's Task.geom_pairs, ptejax/sim/tasks)")
    parser.add_argument("--max-contact-points", type=count_arg, default="auto",
                        help="MJX keeps the n deepest contacts: an int, 'all' (the scene's 64) or 'auto' (the task's Task.contact_points, ptejax/sim/tasks)")


def physics_kwargs(args) -> dict:
    """The EnvConfig fields set by add_physics_arguments' flags."""
    return dict(solver_iterations=args.iterations, ls_iterations=args.ls_iterations,
                max_geom_pairs=args.max_geom_pairs, max_contact_points=args.max_contact_points)
