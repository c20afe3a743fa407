"""The evaluation's staged programs (draws -> one rollout program -> reads) against the fused
functions they replace, from the same keys: `mjcomm.game.loss.run_accuracy_matrices`,
`mjcomm.evaluation.metrics.intent_energies`, `mjcomm.evaluation.metrics.train_observers` with
`episode_sampler`, and the causal check written out here as one program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm.core import config as C
from mjcomm.core.intents import sample_intents
from mjcomm.evaluation import metrics as M
from mjcomm.game import agents
from mjcomm.game import episodes as E
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.physics.arm import load_arm

from .conftest import TINY, check_jit

N_RUNS = 2


@pytest.fixture(scope="module")
def setup():
    """Two runs of the tiny config (P = 3 pairs each) with untrained pairs of their own; the
    second run's observer trains longer, and 4 observer iterations share a rollout call."""
    cfg = C.load_config(TINY).replace(
        eval_batch_size=64, observer_batch_size=16, observer_folds=3, observer_iterations=5
    )
    configs = [cfg, cfg.replace(observer_iterations=9, seed=1)]
    game = G.make_game(load_arm(cfg.arm), cfg)
    p = cfg.population_size
    keys = jax.random.split(jax.random.PRNGKey(7), N_RUNS * p)
    params = jax.vmap(lambda k: G.init_pair(game, k))(keys)
    conditions = game.conditions(N_RUNS * p)
    eval_keys = jax.random.split(jax.random.PRNGKey(11), N_RUNS)
    return cfg, configs, game, params, conditions, eval_keys


def test_record_cuts_and_pads_to_the_program_batch(setup):
    """M episodes in calls of B (two full calls and a padded one) are the episodes of one
    `mjcomm.game.rules.play` of all M."""
    cfg, _, game, params, conditions, _ = setup
    s, m = N_RUNS * cfg.population_size, 2 * cfg.eval_batch_size + 5
    intents = jax.random.randint(jax.random.PRNGKey(1), (s, m), 0, cfg.n_intents)
    noise = jax.vmap(lambda k: G.action_noise(game, k, m))(
        jax.random.split(jax.random.PRNGKey(2), s)
    )
    rec = E.record(game, params.sender, intents, noise)
    whole = check_jit(jax.vmap(lambda sd, i, n: G.play(game, sd, i, n).energy))(
        params.sender, intents, noise
    )
    assert rec.energy.shape == (s, m)
    np.testing.assert_allclose(np.asarray(rec.energy), np.asarray(whole), rtol=1e-5)


def fused_causal(game, params, conditions, keys, batch):
    """The causal check's receivers as one program: each sender's fresh episodes (its key split
    in four: intents, action noise, observation noise, permutation), observations permuted
    across the batch, read by its own receiver."""
    p_run = game.config.population_size
    runs, cond = G.split_runs((params, conditions), p_run)
    cond = jax.tree_util.tree_map(lambda x: x[:, 0], cond)

    def per_run(p, cnd, k):
        def one(sender, receiver, k1):
            ki, ka, ko, kp = jax.random.split(k1, 4)
            intents = sample_intents(ki, cnd.probs, batch)
            episodes = G.generate(game, sender, intents, ka, cnd)
            obs = G.receiver_view(game, episodes, ko, cnd.energy_input)
            obs = obs[jax.random.permutation(kp, batch)]
            logits = GL.mask_logits(agents.receiver_logits(receiver, obs), cnd.n_intents)
            return jnp.mean(jnp.argmax(logits, -1) == intents)

        return jax.vmap(one)(p.sender, p.receiver, jax.random.split(k, p_run))

    return jax.vmap(per_run)(runs, cond, keys)


def test_evaluation_gives_the_fused_functions_numbers(setup):
    """Every figure of `mjcomm.evaluation.metrics.Evaluation` against the fused functions from the
    same
    keys: runs of 5 and 9 observer iterations, 4 iterations a rollout call."""
    cfg, configs, game, params, conditions, keys = setup
    got = M.Evaluation(game, params, conditions, configs, keys).run(params)
    assert E.accuracy_matrices_program(game).started  # the programs compiled ahead ran
    p_run, batch = cfg.population_size, cfg.eval_batch_size
    k_cp, k_obs, k_init, k_shuf, k_phi = (
        jax.vmap(lambda k: jax.random.split(k, 5))(keys)[:, i] for i in range(5)
    )
    matrices = check_jit(lambda p, c, k: GL.run_accuracy_matrices(game, p, c, k, batch))(
        params, conditions, k_cp
    )
    causal = check_jit(lambda p, c, k: fused_causal(game, p, c, k, batch))(
        params, conditions, k_shuf
    )
    tol = 1.5 / batch  # an argmax flipped by float rounding (here they are equal)
    for r, run_cfg in enumerate(configs):
        out = got[r]
        np.testing.assert_allclose(out["accuracy_matrix"], np.asarray(matrices[r]), atol=tol)
        np.testing.assert_allclose(
            out["causal"]["receivers_shuffled"], np.asarray(causal[r]), atol=tol
        )
        run_params = jax.tree_util.tree_map(lambda x, r=r: x[r * p_run : (r + 1) * p_run], params)
        cond = jax.tree_util.tree_map(lambda x, r=r: x[r * p_run], conditions)
        per = max(64, batch // run_cfg.n_intents)
        phi = M.intent_energies(game, run_params.sender, k_phi[r], run_cfg.n_intents, per, cond)
        np.testing.assert_allclose(out["energy"]["mean"], np.asarray(phi).mean(-1), rtol=1e-5)
        check_observer(game, run_cfg, run_params, cond, k_init[r], k_obs[r], out["observer"])


def check_observer(game, run_cfg, run_params, cond, k_init, k_obs, observer):
    """``observer`` (one run's eval.json entry) against `train_observers` with
    `episode_sampler`, from the same keys."""
    p_run = run_cfg.population_size
    folds = M.observer_folds(p_run, run_cfg.observer_folds, run_cfg.seed)
    mask = np.zeros((len(folds), p_run), bool)
    for f, (train, _) in enumerate(folds):
        mask[f, train] = True
    init = {
        kind: M.observer_params(
            jax.random.fold_in(k_init, i),
            len(folds),
            game.observation_size(kind),
            run_cfg.n_intents,
            run_cfg.hidden_size,
            game.n_intents,
        )
        for i, kind in enumerate(M.OBSERVER_INPUTS)
    }
    sample = M.episode_sampler(
        game, run_params.sender, cond, run_cfg.observer_batch_size, M.OBSERVER_INPUTS
    )
    n = run_cfg.observer_iterations

    def fused(p, k):
        return M.train_observers(sample, mask, p, cond.n_intents, n, run_cfg.learning_rate, k)

    curves, shuffled = check_jit(fused)(init, k_obs)
    tol = 1.5 / run_cfg.observer_batch_size  # one test episode (here they are equal)
    assert observer["iterations"] == n
    for kind in M.OBSERVER_INPUTS:
        want = M.ObserverResult(np.asarray(curves[kind])).summary()
        have = observer[kind]
        np.testing.assert_allclose(have["curve_mean"], want["curve_mean"], atol=tol)
        np.testing.assert_allclose(have["final_per_fold"], want["final_per_fold"], atol=tol)
        np.testing.assert_allclose(
            have["shuffled_messages"], float(np.mean(shuffled[kind])), atol=tol
        )
