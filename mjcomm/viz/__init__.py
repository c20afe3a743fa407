"""Visualisation: gesture clips (`render`), figures (`plots`) and the run report (`report`).
Imports `training` and below."""
