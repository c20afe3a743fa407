"""Training: the population trainer (`population`), one run with checkpoints and resume (`run`) and
grids of runs as one population (`grid`). Imports `evaluation` and below."""
