"""Visualisation of runs: a recorder hook for the loops, and its Rerun implementation."""
