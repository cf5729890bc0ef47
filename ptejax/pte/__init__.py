"""Proleptic temporal ensembling: the ensembler, the adaptive schedules and the per-lane action selection."""
