"""The base layer: the typed config, intent distributions, seed derivation, sharding, checkpoints
and compiled programs. Imports only `mjcomm.physics` (the config validates arm, view and linalg
names against it)."""
