"""mujoco.mjx, imported without the lines it prints on stdout when its optional Warp backend is missing.

Every module that needs MJX imports it from here (`from ptejax.util.quiet import mjx`), so our
output (tables, CSVs piped from stdout) never starts with "Failed to import warp".
"""
import contextlib
import io
import sys

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from mujoco import mjx  # noqa: E402  (MJX prints "Failed to import warp: ..." at import)

# Anything else MJX printed is passed on unchanged; only the Warp notices are dropped.
sys.stdout.write("".join(line for line in _printed.getvalue().splitlines(keepends=True) if "warp" not in line.lower()))

__all__ = ["mjx"]
