"""Cross-play up to the arm's mirror images: is a pair that reads no one else on a mirror image
of the others' code?

    python eval/mirror_cp.py RUN_DIR [RUN_DIR ...] [--episodes 512] [--out FILE.json]

For every trained run, each sender plays its own episodes acting as each of the arm's 4 mirror
images g (`mjcomm.physics.arm.Arm.mirror_signs`: the identity, the reflections x -> -x and
y -> -y, the half turn about the vertical), and every receiver of the run reads them: one
accuracy matrix (P, P) per image, sender i (rows) read by receiver j (columns), on ``--episodes``
fresh episodes per sender under the run's own noise. Each image moves the arm exactly as the
physics allows at the same energy, so which image a pair's code uses is a convention the
physics leaves to chance. The printout gives CP as trained beside CP with each pair (sender
and receiver together) taken in the mirror image that makes the pairs agree best (`aligned`):
what CP would be if the pairs had agreed on that convention.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjcomm.cli.common import trained_runs_args, write_recipe_json
from mjcomm.core.intents import sample_intents
from mjcomm.game import agents
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.training import run as R

IMAGES = ("identity", "x -> -x", "y -> -y", "half turn")
"""The rows of `mjcomm.physics.arm.Arm.mirror_signs`, in order."""


def mirror_matrices(run_dir: Path, episodes: int, seed: int = 0) -> np.ndarray:
    """(4, P, P) accuracy of sender i acting as mirror image g, read by receiver j."""
    game, params = R.load_population(run_dir)
    if game.config.start_pose != "rest":
        raise ValueError(
            f"it starts at start_pose={game.config.start_pose!r}, which has no mirror image: "
            "a sender's mirror images move the arm as the physics allows only from rest"
        )
    cond = game.condition()
    signs = game.arm.mirror_signs()  # (4, nv)
    _check_group(signs)
    group = jnp.asarray(signs, jnp.float32)
    n_pairs = jax.tree_util.tree_leaves(params)[0].shape[0]

    def per_sender(sender, key, signs):
        ki, ka, ko = jax.random.split(key, 3)
        intents = sample_intents(ki, cond.probs, episodes)
        mirrors = jnp.broadcast_to(signs, (episodes, signs.shape[0]))
        ep = G.generate(game, sender, intents, ka, cond, mirrors=mirrors)
        obs = G.receiver_view(game, ep, ko, cond.energy_input, cond.energy_unit)
        logits = jax.vmap(agents.receiver_logits, in_axes=(0, None))(params.receiver, obs)
        logits = GL.mask_logits(logits, cond.n_intents)
        return jnp.mean(jnp.argmax(logits, axis=-1) == intents[None], axis=-1)  # (P,)

    keys = jax.random.split(jax.random.PRNGKey(seed), n_pairs)  # the same episodes per image
    one_image = jax.jit(jax.vmap(per_sender, in_axes=(0, 0, None)))
    return np.stack([np.asarray(one_image(params.sender, keys, g)) for g in group])


def _check_group(group: np.ndarray) -> None:
    """The rows of ``group`` compose as `aligned` assumes: row g times row h is row g XOR h."""
    for g in range(4):
        for h in range(4):
            assert np.array_equal(group[g] * group[h], group[g ^ h]), (g, h)


def aligned(matrices: np.ndarray, images: np.ndarray) -> np.ndarray:
    """(P, P) accuracies with pair i (sender and receiver) taken in its mirror image images[i].

    Receiver j in image h reads sender i in image g as the trained receiver reads sender i in
    image h^-1 g. The 4 images form the group Z2 x Z2 (each is its own inverse, and with the
    reflections as bits, x -> -x = 1 and y -> -y = 2, the half turn = 3 is their product), so
    h^-1 g is g XOR h."""
    n_pairs = matrices.shape[1]
    i, j = np.meshgrid(np.arange(n_pairs), np.arange(n_pairs), indexing="ij")
    return matrices[images[i] ^ images[j], i, j]


def summary(matrices: np.ndarray) -> dict:
    """CP as trained, and CP with each pair in the mirror image that maximises it (coordinate
    ascent over the pairs' images from the identity; pair 0 stays as trained, since only the
    images relative to one another matter)."""
    n_pairs = matrices.shape[1]
    off = ~np.eye(n_pairs, dtype=bool)
    images = np.zeros(n_pairs, dtype=int)
    changed = True
    while changed:
        changed = False
        for i in range(1, n_pairs):
            scores = []
            for g in range(len(IMAGES)):
                trial = images.copy()
                trial[i] = g
                scores.append(aligned(matrices, trial)[off].mean())
            best = int(np.argmax(scores))
            if scores[best] > scores[images[i]] + 1e-12:
                images[i], changed = best, True
    return {
        "cp": round(float(matrices[0][off].mean()), 3),
        "cp_aligned": round(float(aligned(matrices, images)[off].mean()), 3),
        "images": [IMAGES[g] for g in images],
    }


def main(argv: list[str] | None = None) -> None:
    args = trained_runs_args("mirror_cp", __doc__.splitlines()[0], 512, "episodes per sender", argv)
    out = {"episodes": args.episodes, "images": list(IMAGES), "runs": {}}
    for d in args.runs:
        try:
            matrices = mirror_matrices(d, args.episodes)
        except ValueError as e:  # mirror images are no symmetry (ArmError, a held start pose)
            sys.exit(f"mirror_cp: {d}: {e}")
        s = summary(matrices)
        out["runs"][str(d)] = dict(s, matrices=np.round(matrices, 3).tolist())
        print(f"{d}: CP {s['cp']:.3f} as trained, {s['cp_aligned']:.3f} with the pairs in")
        print(f"  the mirror images {', '.join(s['images'])}")
    if args.out:
        write_recipe_json(args.out, "eval/mirror_cp.py", argv, out)


if __name__ == "__main__":
    main()
