"""Batched headless runs: compiled closed loops over a batch of runs, metrics per run."""
