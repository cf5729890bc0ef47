"""ptejax: Proleptic Temporal Ensemble (PTE) for ACT policies, in pure JAX, on an MJX bimanual robot."""
