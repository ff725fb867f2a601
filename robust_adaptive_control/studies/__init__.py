"""Robustness studies and gain tuning over the batched runs: study files, sweeps, summaries."""
