"""Each pair's messages and what they cost in its own loss: cross-entropy and lambda Phi/Phi_unit.

    python eval/message_costs.py RUN_DIR [RUN_DIR ...] [--episodes 256] [--out FILE.json]

For every pair of each trained run, message m is what the sender does for intent m; it is
played ``--episodes`` times with the training noise and read by the pair's own receiver
(`mjcomm.game.assignment.message_costs`). The printout gives per pair and message the
cross-entropy (nats), the energy term lambda Phi / Phi_unit (nats) and their sum, the cost by
which `intent_assignment = "sorted"` orders a pair's messages. It shows which term sorts them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np

from mjcomm.cli.common import trained_runs_args
from mjcomm.game import assignment as A
from mjcomm.game import loss as GL
from mjcomm.training import run as R


def costs(run_dir: Path, episodes: int, seed: int = 0) -> dict:
    """{"cross_entropy": (P, N), "energy_term": (P, N)} of one run (nats), as lists."""
    game, params = R.load_population(run_dir)
    cond = game.condition()
    first, k = GL.active_window(cond, cond.iterations - 1)

    def one(pair, key, energy_only):
        return A.message_costs(game, pair, cond, key, first, k, episodes, energy_only)

    f = jax.jit(jax.vmap(one, in_axes=(0, 0, None)), static_argnums=2)
    n_pairs = jax.tree_util.tree_leaves(params)[0].shape[0]
    keys = jax.random.split(jax.random.PRNGKey(seed), n_pairs)
    lam = float(cond.energy_weight)
    energy = np.asarray(f(params, keys, True))
    total = np.asarray(f(params, keys, False))
    n = int(cond.n_intents)
    return {
        "energy_weight": lam,
        "cross_entropy": np.round((total - lam * energy)[:, :n].astype(float), 3).tolist(),
        "energy_term": np.round((lam * energy)[:, :n].astype(float), 3).tolist(),
    }


def main(argv: list[str] | None = None) -> None:
    args = trained_runs_args(
        "message_costs", __doc__.splitlines()[0], 256, "episodes per message", argv
    )
    result = {}
    for d in args.runs:
        result[d.name] = r = costs(d, args.episodes)
        print(f"{d.name} (lambda = {r['energy_weight']:g})")
        for p, (ce, e) in enumerate(zip(r["cross_entropy"], r["energy_term"], strict=True)):
            print(f"  pair {p}: cross-entropy {ce}  lambda Phi/Phi_unit {e}")
    if args.out:
        from mjcomm.core.checkpoint import provenance

        record = {
            "command": "python eval/message_costs.py " + " ".join(sys.argv[1:]),
            "episodes": args.episodes,
            "runs": result,
            "provenance": provenance(),
        }
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
