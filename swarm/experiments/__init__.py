"""Sweeps of trials: run in worker processes, resumable CSV of results, statistics."""
