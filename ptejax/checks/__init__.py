"""Self-checks run as programs (multi-process sharding)."""
