"""The intent -> message assignment step (intent_assignment='sorted'): hand-built costs with
known permutations, the relabelling's exactness, and its place in population training."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from numpy.testing import assert_allclose

from mjcomm.core import config as C
from mjcomm.core.intents import intent_probs
from mjcomm.game import assignment as A
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.training import population as Pop

from .conftest import check_jit


def _perm(costs, n, first, k):
    probs = jnp.asarray(intent_probs(n), jnp.float32)
    return np.asarray(A.sorted_assignment(jnp.asarray(costs, jnp.float32), probs, first, k))


def test_sorted_assignment_gives_the_more_frequent_intent_the_cheaper_message():
    # all three in: message 1 is cheapest, then 2, then 0
    assert _perm([3.0, 1.0, 2.0], 3, 0, 3).tolist() == [1, 2, 0]
    # frequency curriculum, stage 2 of 4: only intents 0 and 1 are sorted, 2 and 3 stay
    assert _perm([5.0, 1.0, 0.0, 9.0], 4, 0, 2).tolist() == [1, 0, 2, 3]
    # rarest-first window [2, 4): intent 2 (the more frequent of the two) gets message 3
    assert _perm([0.0, 0.0, 4.0, 2.0], 4, 2, 2).tolist() == [0, 1, 3, 2]
    # already sorted: the identity
    assert _perm([1.0, 2.0, 3.0], 3, 0, 3).tolist() == [0, 1, 2]
    # uniform intents tie in frequency: still a permutation onto the index order
    probs = jnp.full((3,), 1 / 3)
    perm = A.sorted_assignment(jnp.asarray([2.0, 0.0, 1.0]), probs, 0, 3)
    assert np.asarray(perm).tolist() == [1, 2, 0]


def test_a_sort_applies_only_when_its_gain_exceeds_its_standard_errors():
    """`significant` by hand: probs (0.5, 0.3, 0.2), costs (3, 1, 2), sorted perm (1, 2, 0).
    Message 0 goes to intent 2, 1 to 0, 2 to 1, so q = (0.2, 0.5, 0.3), p - q = (0.3, -0.2,
    -0.1), the gain 0.3*3 - 0.2*1 - 0.1*2 = 0.5 and its sd sqrt(sum ((p - q) s)^2)."""
    probs = jnp.asarray([0.5, 0.3, 0.2])
    costs = jnp.asarray([3.0, 1.0, 2.0])
    perm = A.sorted_assignment(costs, probs, 0, 3)
    assert np.asarray(perm).tolist() == [1, 2, 0]
    sems = jnp.asarray([0.5, 0.5, 1.0])
    sd = np.sqrt((0.3 * 0.5) ** 2 + (0.2 * 0.5) ** 2 + (0.1 * 1.0) ** 2)  # 0.2062
    assert 0.5 / sd == pytest.approx(2.425, abs=1e-3)

    def sig(z, s=sems, c=costs, first=0, k=3):
        p = A.sorted_assignment(c, probs, first, k)
        return np.asarray(A.significant(p, c, s, probs, first, k, z)).tolist()

    assert sig(2.4) == [1, 2, 0]  # 0.5 > 2.4 sd
    assert sig(2.45) == [0, 1, 2]  # 0.5 < 2.45 sd: kept as it is
    assert sig(0.0) == [1, 2, 0] and sig(100.0, s=0 * sems) == [1, 2, 0]  # exact costs
    # already sorted: no gain, the identity at any z
    assert sig(0.0, c=jnp.asarray([1.0, 2.0, 3.0])) == [0, 1, 2]
    # a window [0, 2) of a curriculum: intent 2 outside (cost +inf) stays, its sem ignored
    inf_costs = jnp.asarray([2.0, 1.0, jnp.inf])
    big = jnp.asarray([0.01, 0.01, 1e6])
    # gain (0.5 - 0.3) * (2 - 1) = 0.2, sd 0.2 * sqrt(2) * 0.01
    assert sig(10.0, s=big, c=inf_costs, k=2) == [1, 0, 2]
    assert sig(80.0, s=big, c=inf_costs, k=2) == [0, 1, 2]
    for bad in (-1.0, float("nan")):
        with pytest.raises(C.ConfigError, match=f"assignment_min_z={bad}: must be a finite"):
            C.validate(C.Config(assignment_min_z=bad))


def test_relabel_moves_each_message_with_its_intent_exactly(test_arm):  # not physics under test
    """After relabel(perm), intent i's episode is the old pair's episode of intent perm[i]
    under the same noise (trajectory and energy up to float rounding: the one-hot row sits at
    another place in the first layer's sum), and the receiver's logit i is its old logit
    perm[i]; Adam's moments are permuted as the parameters are."""
    cfg = C.Config(horizon=2, substeps=2, hidden_size=16, batch_size=8, n_intents=4)
    game = G.make_game(test_arm, cfg)
    cond = game.condition()
    params = G.init_pair(game, jax.random.PRNGKey(0))
    params = params._replace(sender=jax.tree_util.tree_map(lambda x: x * 5.0, params.sender))
    perm = jnp.asarray([2, 0, 3, 1], jnp.int32)
    offset = test_arm.nq + test_arm.nv + 1
    new = A.relabel(params, perm, offset)
    intents = jnp.asarray([0, 1, 2, 3, 0, 1, 2, 3], jnp.int32)
    key = jax.random.PRNGKey(3)
    gen = check_jit(lambda s, i: G.generate(game, s, i, key, cond))
    old_ep, new_ep = gen(params.sender, perm[intents]), gen(new.sender, intents)
    assert_allclose(np.asarray(new_ep.energy), np.asarray(old_ep.energy), rtol=1e-5)
    assert_allclose(
        np.asarray(new_ep.trajectory.qpos), np.asarray(old_ep.trajectory.qpos), 1e-5, 1e-6
    )
    assert float(jnp.std(old_ep.energy)) > 0  # the messages do differ
    obs = jax.random.normal(jax.random.PRNGKey(4), (5, game.receiver_size))
    from mjcomm.game import agents

    old_logits = agents.receiver_logits(params.receiver, obs)
    new_logits = agents.receiver_logits(new.receiver, obs)
    assert_allclose(np.asarray(new_logits), np.asarray(old_logits)[:, np.asarray(perm)], 1e-6)
    # Adam state: the moments move with their parameters
    opt = optax.adam(0.1)
    grads = jax.tree_util.tree_map(jnp.ones_like, params)
    state = opt.update(grads, opt.init(params), params)[1]
    moved = A.relabel_tree(state, perm, offset)
    for got, want in zip(
        jax.tree_util.tree_leaves(moved),
        jax.tree_util.tree_leaves(
            (
                state[0]._replace(
                    mu=A.relabel(state[0].mu, perm, offset), nu=A.relabel(state[0].nu, perm, offset)
                ),
                state[1],
            )
        ),
        strict=True,
    ):
        assert_allclose(np.asarray(got), np.asarray(want))


def test_sort_pair_gives_an_expensive_message_to_the_rarest_intent(test_arm):
    """A pair whose message for intent 0 drives the motors hard (its one-hot row is large) and
    whose receiver reads nothing (equal cross-entropies): sort_pair moves that message to the
    rarest intent and the cheapest to intent 0."""
    cfg = C.Config(
        horizon=2, substeps=2, hidden_size=16, batch_size=8, n_intents=3, energy_weight=1.0
    )
    game = G.make_game(test_arm, cfg)
    cond = game.condition()
    params = G.init_pair(game, jax.random.PRNGKey(0))
    offset = test_arm.nq + test_arm.nv + 1
    first = params.sender["layers"][0]
    first["w"] = first["w"].at[offset].multiply(50.0)
    params.sender["layers"][-1]["w"] = params.sender["layers"][-1]["w"] * 20.0
    last = params.receiver["layers"][-1]
    last["w"], last["b"] = jnp.zeros_like(last["w"]), jnp.zeros_like(last["b"])
    opt_state = optax.adam(0.1).init(params)
    step = jnp.asarray(cfg.iterations - 1)
    key = jax.random.PRNGKey(5)
    costs, _ = A.message_costs(game, params, cond, key, *GL.active_window(cond, step))
    assert int(jnp.argmax(costs)) == 0
    # the cost is the cross-entropy (log 3: the receiver reads nothing) + lambda (1) x energy
    energy, _ = A.message_costs(
        game, params, cond, key, *GL.active_window(cond, step), energy_only=True
    )
    assert_allclose(np.asarray(costs - energy), np.log(3), rtol=1e-5)
    _, _, perm = check_jit(lambda p, o: A.sort_pair(game, p, o, cond, key, step))(params, opt_state)
    perm = np.asarray(perm)
    assert perm[2] == 0 and perm[0] == int(jnp.argmin(costs))
    assert sorted(perm.tolist()) == [0, 1, 2]
    # a gain this large passes a test of 3 standard errors
    sort_z = check_jit(lambda p, o: A.sort_pair(game, p, o, cond, key, step, min_z=3.0))
    assert np.asarray(sort_z(params, opt_state)[2]).tolist() == perm.tolist()
    # every intent's message the same (a silent pair's): their costs differ by noise alone, so
    # a sort by energy swaps them (and the receiver's prior with them), one that asks for two
    # standard errors keeps them
    same = jax.tree_util.tree_map(lambda x: x, params)
    w = same.sender["layers"][0]["w"]
    same.sender["layers"][0]["w"] = w.at[offset : offset + 3].set(w[offset + 1])
    window = GL.active_window(cond, step)
    energy, sems = A.message_costs(game, same, cond, key, *window, energy_only=True)
    assert np.all(np.asarray(sems) > 0)
    assert np.ptp(np.asarray(energy)) < 2 * float(jnp.max(sems))  # they tie within the noise

    def sort_same(z):
        return check_jit(lambda p, o: A.sort_pair(game, p, o, cond, key, step, True, z))(
            same, opt_state
        )[2]

    assert np.asarray(sort_same(0.0)).tolist() != [0, 1, 2]  # moved by noise
    assert np.asarray(sort_same(2.0)).tolist() == [0, 1, 2]


def test_sorted_training_is_learned_training_then_a_sort_after_each_chunk(tiny_setup):
    """One chunk of population training with intent_assignment='sorted' (assignment_every =
    log_every) equals one chunk with 'learned' followed by sort_pair on each pair (its key
    fold_in(key, 11), the chunk's last step), so the step sits where the docs say and changes
    nothing else. An assignment_every that log_every does not divide is refused."""
    cfg, learned, plain = tiny_setup  # its trainer: compiled once for the session
    p = cfg.population_size
    every = cfg.log_every  # a step after the first chunk
    sorted_cfg = cfg.replace(intent_assignment="sorted", assignment_every=every)
    sorted_game = G.make_game(learned.arm, sorted_cfg)
    keys = Pop.pair_keys(cfg.seed, p)
    state, _ = plain.step(plain.init(keys, learned.conditions(p)))
    trainer = Pop.make_trainer(sorted_game)
    got, _ = trainer.step(trainer.init(keys, sorted_game.conditions(p)))

    def by_hand(s):
        step = s.iteration - s.condition.curriculum_iterations - 1
        key = jax.random.fold_in(s.key, 11)
        return A.sort_pair(learned, s.params, s.opt_state, s.condition, key, step)

    params, opt_state, perm = jax.vmap(by_hand)(state)
    for a, b in zip(
        jax.tree_util.tree_leaves((got.params, got.opt_state)),
        jax.tree_util.tree_leaves((params, opt_state)),
        strict=True,
    ):
        assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    perm = np.asarray(perm)
    assert perm.shape == (p, cfg.n_intents)
    # some pair was relabelled, so the comparison can fail when the step is missing
    assert np.any(perm != np.arange(cfg.n_intents))
    with pytest.raises(C.ConfigError, match="assignment_every=30"):
        C.validate(sorted_cfg.replace(assignment_every=30))


def test_assignment_rollouts_count_the_steps_is_due_marks():
    """The budget's count of the assignment steps' rollouts (`rollouts`) is the number of
    protocol steps after which the trainer sorts (`is_due`), times 32 episodes per intent:
    1500 protocol steps sorted every 50 roll out 30 steps x 10 intents x 32 = 9600 episodes,
    and 95 steps every 50 one step (its second would follow step 100)."""
    assert A.rollouts(1500, 50, 10) == 30 * 10 * 32 == 9600
    assert A.rollouts(95, 50, 10) == 320 and A.rollouts(49, 50, 10) == 0
    for protocol, every in [(1500, 50), (95, 50), (120, 48), (7, 1)]:
        due = A.is_due(np.arange(1, protocol + 1), every)
        assert int(np.sum(due)) * 10 * A.EPISODES_PER_INTENT == A.rollouts(protocol, every, 10)
