"""An external method for `mjcomm benchmark`: a random codebook sender, a supervised receiver.

    mjcomm benchmark --method docs/examples/my_method.py:Codebook --scale 0.05 --out runs/codebook

Each pair draws one fixed torque command per intent (held for the whole episode); its receiver
learns to read the noisy trajectories by cross-entropy on fresh episodes of its own sender.
Pairs never coordinate, so their codebooks differ: high SP, CP near chance.
"""

import jax

from mjcomm.game.agents import receiver_logits
from mjcomm.methods import Agents, Task
from mjcomm.methods.baselines import fit_receivers, fresh_receivers


def codebook_sender(params, observation):
    n = params["codebook"].shape[0]  # the observation ends with the one-hot intent (N,)
    return observation[-n:] @ params["codebook"]  # (nu,) pre-squash command


class Codebook:
    name = "codebook"

    def train(self, task: Task, keys: jax.Array) -> Agents:
        n_pairs = keys.shape[0]
        shape = (task.n_intents, task.action_size)
        senders = {"codebook": jax.vmap(lambda k: jax.random.normal(k, shape))(keys)}
        receivers = fresh_receivers(task, jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys))
        batch = 64
        iterations = max(1, min(200, task.episodes // batch))  # within the budget
        fit = jax.jit(
            lambda s, r, k: fit_receivers(task, codebook_sender, s, r, k, iterations, batch)
        )
        data_keys = jax.vmap(lambda k: jax.random.fold_in(k, 2))(keys)  # pair i: keys[i] alone
        receivers, _ = fit(senders, receivers, data_keys)
        assert n_pairs == jax.tree_util.tree_leaves(receivers)[0].shape[0]
        return Agents(senders, receivers, codebook_sender, receiver_logits)
