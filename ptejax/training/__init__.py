"""Training: the ACT train loop and on-policy (DAgger) collection rounds."""
