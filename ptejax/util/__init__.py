"""Plumbing every layer uses: atomic files, command lines, checkpoints, run logs, profiles, devices."""
