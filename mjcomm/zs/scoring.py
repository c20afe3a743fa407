"""One task's figures (`score_task`): every sender of the method and the pool in one rollout
(`Groups`, `sampler`), the evaluation's own receivers fitted on fresh episodes (`fit_receivers`:
a best response per sender, reading the trajectory or the energy alone, and the external
observers), the accuracies of every receiver on fresh episodes (`measure`), and the
normalisation by the best responses. The figures are listed in `mjcomm.zs.benchmark`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm import methods as M
from mjcomm.core.intents import sample_intents
from mjcomm.evaluation.metrics import cp_jackknife_sem, cp_mean, spearman
from mjcomm.evaluation.stats import aggregate
from mjcomm.game import agents as A
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.methods.baselines import fresh_receivers
from mjcomm.zs import pool as PL
from mjcomm.zs.results import (
    METRICS,
    NORMALISED,
)


@dataclasses.dataclass(frozen=True)
class Sizes:
    """Evaluation sizes at one scale (see the module docstring)."""

    population_size: int
    iterations: int
    batch: int
    eval_draws: int

    @classmethod
    def at(cls, scale: float, suite: dict) -> Sizes:
        batch = max(64, round(512 * scale))
        return cls(
            population_size=max(3, round(suite["population_size"] * scale)),
            iterations=max(100, round(1000 * scale)),
            batch=batch,
            eval_draws=math.ceil(max(512, 4096 * scale) / batch),
        )


class Groups:
    """The senders and receivers a task's evaluation plays: the method's, then each pool group."""

    def __init__(self, method: M.Agents, pool: list[PL.PoolGroup]):
        self.names = ["method"] + [g.name for g in pool]
        self.agents = [method] + [g.agents for g in pool]
        self.sizes = [a.size for a in self.agents]
        self.start = np.cumsum([0] + self.sizes)[:-1].tolist()
        self.total = int(sum(self.sizes))

    def slice(self, g: int) -> slice:
        return slice(self.start[g], self.start[g] + self.sizes[g])


def sampler(task: M.Task, groups: Groups, batch: int) -> Callable:
    """sample(key) -> (views (A, B, D), energy views (A, B, 1), intents (A, B), energy (A, B))
    of every sender of every group, all in one rollout: each actor's controller evaluates every
    group's sender function on its state and keeps its own group's action (the MLPs cost
    little beside the physics, and one rollout in a program compiles once, not once a group)."""
    game = task.game
    probs = jnp.asarray(game.probs, jnp.float32)
    group_of = jnp.asarray(np.repeat(np.arange(len(groups.sizes)), groups.sizes), jnp.int32)
    index_in = jnp.asarray(
        np.concatenate([np.arange(n) for n in groups.sizes]), jnp.int32
    )  # the actor's index within its group

    def policy(actor, obs):
        g_actor, i_actor = actor
        actions = []
        for agents, n in zip(groups.agents, groups.sizes, strict=True):
            i = jnp.clip(i_actor, 0, n - 1)
            params = jax.tree_util.tree_map(lambda x, i=i: x[i], agents.sender_params)
            actions.append(agents.sender(params, obs))
        return jnp.stack(actions)[g_actor]

    def sample(key):
        def one(g, i, k):
            ki, ka, ko = jax.random.split(k, 3)
            intents = sample_intents(ki, probs, batch)
            ep = G.generate(game, (g, i), intents, ka, policy=policy)
            view = G.observe(game, ep, ko, "trajectory")
            return view, G.observe(game, ep, ko, "energy"), intents, ep.energy

        return jax.vmap(one)(group_of, index_in, jax.random.split(key, groups.total))

    return sample


def accuracy(logits_fn, params, views, intents) -> jax.Array:
    """Accuracy (R, A) of each of R receivers on each of A senders' episodes."""

    def per_receiver(p):
        logits = jax.vmap(jax.vmap(logits_fn, (None, 0)), (None, 0))(p, views)
        return jnp.mean(jnp.argmax(logits, -1) == intents, axis=-1)

    return jax.vmap(per_receiver)(params)


def self_play(task: M.Task, agents: M.Agents, key: jax.Array, episodes: int = 2048) -> np.ndarray:
    """(A,) each pair's self-play accuracy on ``episodes`` fresh episodes of its sender (drawn in
    batches of 512), under ``task``'s rules."""
    groups = Groups(agents, [])
    batch = min(512, episodes)
    sample = jax.jit(sampler(task, groups, batch))
    total = np.zeros(agents.size)
    draws = math.ceil(episodes / batch)
    for i in range(draws):
        views, _, intents, _ = sample(jax.random.fold_in(key, i))
        acc = accuracy(agents.receiver, agents.receiver_params, views, intents)
        total += np.diag(np.asarray(acc))
    return total / draws


ENERGY_READERS = ("best_response_energy", "energy")
"""The evaluation's receivers that read Phi / Phi_unit alone (`fit_receivers`)."""


def _observer_masks(groups: Groups, n_seeds: int) -> np.ndarray:
    """(1 + S, A) which senders each observer trains on: the pool's, then each population's."""
    n_method = groups.sizes[0]
    p_pop = n_method // n_seeds
    masks = np.zeros((1 + n_seeds, groups.total), np.float32)
    masks[0, n_method:] = 1.0
    for s in range(n_seeds):
        masks[1 + s, s * p_pop : (s + 1) * p_pop] = 1.0
    return masks


def _fresh_evaluation_receivers(
    task: M.Task, groups: Groups, n_observers: int, k_br: jax.Array, k_obs: jax.Array
) -> dict:
    """Initial parameters of every receiver `fit_receivers` trains (leading axis: A or 1 + S)."""
    h, n = task.config.hidden_size, task.n_intents

    def energy_readers(key, count):
        return jax.vmap(lambda k: A.receiver_init(k, 1, n, h))(jax.random.split(key, count))

    return {
        "best_response": fresh_receivers(task, jax.random.split(k_br, groups.total), h),
        "trajectory": fresh_receivers(task, jax.random.split(k_obs, n_observers), h),
        "energy": energy_readers(jax.random.fold_in(k_obs, 1), n_observers),
        "best_response_energy": energy_readers(jax.random.fold_in(k_br, 1), groups.total),
    }


def _ce(p, view, intents):
    """Mean cross-entropy of one receiver on one sender's views (B, D)."""
    return jnp.mean(GL.cross_entropy(A.receiver_logits(p, view), intents))


def _observer_loss(p, mask, views, intents):
    """One observer's cross-entropy over the senders its mask (A,) selects; views (A, B, D)."""
    per_sender = jax.vmap(_ce, (None, 0, 0))(p, views, intents)
    return jnp.sum(per_sender * mask) / jnp.sum(mask)


def _receiver_grads(p: dict, masks, views, energy_views, intents, kinds) -> dict:
    """The gradients of the receivers named in ``kinds``: ceilings on their own sender's
    episodes, observers on their masked senders'."""
    inputs = {
        "best_response": views,
        "trajectory": views,
        "best_response_energy": energy_views,
        "energy": energy_views,
    }
    grads = {}
    for k in kinds:
        if k.startswith("best_response"):
            grads[k] = jax.vmap(jax.grad(_ce))(p[k], inputs[k], intents)
        else:
            grads[k] = jax.vmap(jax.grad(_observer_loss), (0, 0, None, None))(
                p[k], masks, inputs[k], intents
            )
    return grads


def _energy_held_out(p: dict, masks, energy_views, intents) -> dict:
    """Accuracy of the energy readers on held-out episodes: (A,) ceilings (own sender),
    (1 + S,) observers (their senders)."""
    acc = accuracy(A.receiver_logits, p["energy"], energy_views, intents)  # (1 + S, A)
    own = jax.vmap(lambda r, v, i: jnp.mean(jnp.argmax(A.receiver_logits(r, v), -1) == i))
    return {
        "best_response_energy": own(p["best_response_energy"], energy_views, intents),
        "energy": jnp.sum(acc * masks, -1) / jnp.sum(masks, -1),
    }


def _keep_better(best: dict, score: dict, p: dict, acc: dict) -> tuple[dict, dict]:
    """Each energy reader's parameters and score, replaced where ``acc`` beats ``score``."""
    better = {k: acc[k] > score[k] for k in ENERGY_READERS}
    best = {
        k: jax.tree_util.tree_map(
            lambda b, x, w=better[k]: jnp.where(w.reshape((-1,) + (1,) * (x.ndim - 1)), x, b),
            best[k],
            p[k],
        )
        for k in ENERGY_READERS
    }
    return best, {k: jnp.maximum(score[k], acc[k]) for k in ENERGY_READERS}


def fit_receivers(task: M.Task, groups: Groups, n_seeds: int, sizes: Sizes, key: jax.Array) -> dict:
    """Trains the evaluation's own receivers on fresh episodes, all in one scan:
    'best_response' (A,) one trajectory receiver per sender and 'best_response_energy' (A,)
    one reading Phi / Phi_unit alone (the ceilings of the trajectory and the energy figures);
    'trajectory' and 'energy' (1 + S,) observers: one trained on the pool's senders, then one
    per population. The energy readers then replay their episodes (`REPLAY_EPOCHS`), each kept
    at its best epoch on held-out episodes."""
    sample = sampler(task, groups, sizes.batch)
    masks = _observer_masks(groups, n_seeds)
    k_br, k_obs, k_data = jax.random.split(key, 3)
    params = _fresh_evaluation_receivers(task, groups, len(masks), k_br, k_obs)
    optimizer = optax.adam(3e-3)
    masks = jnp.asarray(masks)

    def step(carry, k):
        p, s = carry
        views, energy_views, intents, _ = sample(k)
        grads = _receiver_grads(p, masks, views, energy_views, intents, tuple(params))
        updates, s = _update(optimizer, grads, s, p)
        return (optax.apply_updates(p, updates), s), (energy_views, intents)

    def replay(carry, batch):
        """One more step of the receivers that read the energy alone, on a stored batch."""
        p, s = carry
        energy_views, intents = batch
        grads = _receiver_grads(p, masks, None, energy_views, intents, ENERGY_READERS)
        sub = {k: p[k] for k in ENERGY_READERS}
        updates, new = _update(optimizer, grads, {k: s[k] for k in ENERGY_READERS}, sub)
        return (dict(p, **optax.apply_updates(sub, updates)), dict(s, **new)), None

    def fit(carry):
        carry, stored = jax.lax.scan(step, carry, keys)
        _, val_energy, val_intents, _ = sample(k_val)
        best = {k: carry[0][k] for k in ENERGY_READERS}
        score = _energy_held_out(carry[0], masks, val_energy, val_intents)

        def epoch(state, k):
            carry, best, score = state
            order = jax.random.permutation(k, sizes.iterations)
            carry, _ = jax.lax.scan(
                replay, carry, jax.tree_util.tree_map(lambda x: x[order], stored)
            )
            acc = _energy_held_out(carry[0], masks, val_energy, val_intents)
            best, score = _keep_better(best, score, carry[0], acc)
            return (carry, best, score), None

        (carry, best, _), _ = jax.lax.scan(
            epoch, (carry, best, score), jax.random.split(k_replay, REPLAY_EPOCHS)
        )
        return dict(carry[0], **best)

    state = {k: jax.vmap(optimizer.init)(v) for k, v in params.items()}
    keys = jax.random.split(k_data, sizes.iterations)
    k_replay, k_val = jax.random.split(jax.random.fold_in(k_data, 1))
    return jax.jit(fit)((params, state))


REPLAY_EPOCHS = 20
"""Extra epochs of the receivers that read the energy alone (ceilings and observers) over the
episodes the evaluation drew for them, each receiver kept at its best epoch on fresh held-out
episodes (early stopping): the rollouts' `Sizes.iterations` steps left even an intent-blind
sender's own energy ceiling below the majority, and more epochs without the held-out check
overfit where the energy tells nothing."""


def _update(optimizer, grads: dict, state: dict, params: dict):
    updates, new_state = {}, {}
    for k in grads:
        updates[k], new_state[k] = jax.vmap(optimizer.update)(grads[k], state[k], params[k])
    return updates, new_state


def measure(task: M.Task, groups: Groups, fitted: dict, sizes: Sizes, key: jax.Array) -> dict:
    """Accuracies on fresh episodes, summed over ``sizes.eval_draws`` draws then averaged:
    'receivers' {group: (R_g, A)}; 'best_response' (A,); 'observer' {kind: (1 + S, A)};
    'shuffled' (P_method,); 'energy' (A, N) mean Phi per intent."""
    sample = sampler(task, groups, sizes.batch)
    n = task.n_intents
    n_method = groups.sizes[0]

    def draw(k):
        views, energy_views, intents, energy = sample(k)
        out = {
            "receivers": {
                name: accuracy(a.receiver, a.receiver_params, views, intents)
                for name, a in zip(groups.names, groups.agents, strict=True)
            },
            "observer": {
                "trajectory": accuracy(A.receiver_logits, fitted["trajectory"], views, intents),
                "energy": accuracy(A.receiver_logits, fitted["energy"], energy_views, intents),
            },
        }
        br = jax.vmap(lambda p, v, i: jnp.mean(jnp.argmax(A.receiver_logits(p, v), -1) == i))
        out["best_response"] = br(fitted["best_response"], views, intents)
        out["best_response_energy"] = br(fitted["best_response_energy"], energy_views, intents)
        perm = jax.random.permutation(jax.random.fold_in(k, 7), views.shape[1])
        method = groups.agents[0]
        own = jax.vmap(
            lambda p, v, i: jnp.mean(
                jnp.argmax(jax.vmap(method.receiver, (None, 0))(p, v[perm]), -1) == i
            )
        )
        out["shuffled"] = own(method.receiver_params, views[:n_method], intents[:n_method])
        total = jax.vmap(lambda e, i: jax.ops.segment_sum(e, i, num_segments=n))(energy, intents)
        count = jax.vmap(lambda e, i: jax.ops.segment_sum(jnp.ones_like(e), i, num_segments=n))(
            energy, intents
        )
        out["energy_sum"], out["energy_count"] = total, count
        return out

    draw = jax.jit(draw)
    acc = None
    for i in range(sizes.eval_draws):
        out = jax.device_get(draw(jax.random.fold_in(key, i)))
        acc = out if acc is None else jax.tree_util.tree_map(np.add, acc, out)
    result = jax.tree_util.tree_map(lambda x: np.asarray(x) / sizes.eval_draws, acc)
    with np.errstate(invalid="ignore", divide="ignore"):
        result["energy"] = acc["energy_sum"] / acc["energy_count"]
    return result


MIN_HEADROOM = 0.05
"""A sender's normalised scores are NaN (left out) unless its best response beats the majority
baseline by this much: below it the score divides by almost nothing (a sender blind to its
intent has best response = majority), and one such sender would swamp the mean."""


def normalised(acc: np.ndarray, best: np.ndarray, majority: float) -> np.ndarray:
    headroom = np.broadcast_to(np.asarray(best) - majority, np.shape(acc))
    with np.errstate(invalid="ignore", divide="ignore"):
        score = (np.asarray(acc) - majority) / headroom
    return np.where(headroom >= MIN_HEADROOM, score, np.nan)


def _nanmean(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.mean(x[np.isfinite(x)])) if np.any(np.isfinite(x)) else float("nan")


def score_task(
    task: M.Task, method: M.Agents, pool: list[PL.PoolGroup], n_seeds: int, sizes: Sizes, key
) -> dict:
    """All figures of one task for the method's S populations (its agents hold S * P pairs,
    population s the pairs s*P .. s*P+P-1) against ``pool``."""
    groups = Groups(method, pool)
    k_fit, k_measure = jax.random.split(key)
    fitted = fit_receivers(task, groups, n_seeds, sizes, k_fit)
    m = measure(task, groups, fitted, sizes, k_measure)
    maj = task.majority
    n_method = groups.sizes[0]
    p_pop = n_method // n_seeds
    best = m["best_response"]  # (A,)
    best_energy = m["best_response_energy"]  # (A,): the ceiling of what Phi alone tells
    within = m["receivers"]["method"]  # (R = method receivers, A senders)
    pool_r = np.concatenate([m["receivers"][g.name] for g in pool], axis=0)  # (M, A)
    pool_idx = np.arange(n_method, groups.total)
    raw = {k: [] for k in METRICS}
    norm = {k: [] for k in NORMALISED}
    rank = np.arange(task.n_intents)
    for s in range(n_seeds):
        idx = np.arange(s * p_pop, (s + 1) * p_pop)
        figures = _population_figures(m, pool_r, idx, pool_idx, s, maj)
        for k, (r, q) in figures.items():
            raw[k].append(float(r))
            norm[k].append(float(q))
        raw["causal_shuffled_sp"].append(float(m["shuffled"][idx].mean()))
        energy = m["energy"][idx]
        rho = [spearman(rank, e) for e in energy if np.all(np.isfinite(e))]
        raw["energy_spearman"].append(float(np.mean(rho)) if rho else float("nan"))
    sems = []
    for s in range(n_seeds):
        idx = np.arange(s * p_pop, (s + 1) * p_pop)
        sems.append(cp_jackknife_sem(within[np.ix_(idx, idx)].T))
    metrics = {}
    for k in METRICS:
        metrics[k] = aggregate(raw[k])
        if k in norm:
            metrics[k]["normalised"] = aggregate(norm[k])
    metrics["cp"]["sem_per_seed"] = sems
    pool_sp = [
        float(np.diag(m["receivers"][g.name][:, groups.slice(i + 1)]).mean())
        for i, g in enumerate(pool)
    ]
    return {
        "rules": M.rules_of(task.config),
        "episodes": task.episodes,
        "population_size": p_pop,
        "majority": maj,
        "metrics": metrics,
        "best_response_method": float(best[:n_method].mean()),
        "best_response_pool": float(best[n_method:].mean()),
        "best_response_energy_method": float(best_energy[:n_method].mean()),
        "best_response_energy_pool": float(best_energy[n_method:].mean()),
        "pool_sp": dict(zip([g.name for g in pool], pool_sp, strict=True)),
        "energy_per_intent_method": np.nanmean(m["energy"][:n_method], axis=0).tolist(),
    }


def _population_figures(
    m: dict, pool_r: np.ndarray, idx: np.ndarray, pool_idx: np.ndarray, s: int, maj: float
) -> dict:
    """{figure: (raw, normalised)} of the method's population ``s`` (its pairs ``idx``; the
    pool's agents ``pool_idx``) from `measure`'s ``m`` and the pool's receivers ``pool_r``
    (M, A): SP, CP, CP to and from the pool, and each observer on the method's and on the
    pool's senders."""
    best, best_energy = m["best_response"], m["best_response_energy"]
    within = m["receivers"]["method"]  # (method receivers, A senders)
    block = within[np.ix_(idx, idx)].T  # (senders, receivers)
    nblock = normalised(block, best[idx][:, None], maj)
    off = ~np.eye(len(idx), dtype=bool)
    to_pool = pool_r[:, idx].T  # (senders, M)
    from_pool = within[np.ix_(idx, pool_idx)].T  # (M senders, receivers)
    figures = {
        "sp": (np.diag(block).mean(), _nanmean(np.diag(nblock))),
        "cp": (cp_mean(block), _nanmean(nblock[off])),
        "cp_to_pool": (to_pool.mean(), _nanmean(normalised(to_pool, best[idx][:, None], maj))),
        "cp_from_pool": (
            from_pool.mean(),
            _nanmean(normalised(from_pool, best[pool_idx][:, None], maj)),
        ),
    }
    for kind, ceiling in (("trajectory", best), ("energy", best_energy)):
        on_method = m["observer"][kind][0, idx]
        on_pool = m["observer"][kind][1 + s, pool_idx]
        figures[f"observer_{kind}_on_method"] = (
            on_method.mean(),
            _nanmean(normalised(on_method, ceiling[idx], maj)),
        )
        figures[f"observer_{kind}_on_pool"] = (
            on_pool.mean(),
            _nanmean(normalised(on_pool, ceiling[pool_idx], maj)),
        )
    return figures
