"""Batch evaluation of a policy over many clips: parallel runs, reports, robustness sweeps."""
