"""Policies: ACT, the camera state estimator, the block tracker, saved-policy files and probes."""
