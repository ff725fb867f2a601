"""Cli layer of robust_adaptive_control."""
