"""Observers: metrics.csv and summary.json, figures, rerun recordings, tlog replay."""
