"""Evaluation: SP/CP and observers of trained pairs (`metrics`), the statistics of the benchmark's
figures (`stats`) and the paper's reported figures (`paper`). Imports `game` and below."""
