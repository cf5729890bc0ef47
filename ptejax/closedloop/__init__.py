"""Policies in the closed loop: the batched rollout, its metrics, sweeps, evaluation and collection."""
