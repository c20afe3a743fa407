"""The games: the embodied game's rules (`rules`), its agents' networks, fused episodes, the
functional environment (`envs`) and the discrete toy game (`discrete`). Imports `core` and
`physics`."""
