"""Demonstration datasets: the on-disk format, imports and exports (LeRobot, ALOHA), data-side speed-ups."""
