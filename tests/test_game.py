"""The embodied game's action noise and frequency curriculum against hand-built cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.core import config as C
from mjcomm.core.intents import intent_probs
from mjcomm.game import loss as GL
from mjcomm.game import rules as G

from .conftest import check_jit

SMALL = dict(horizon=2, substeps=2, hidden_size=16, batch_size=512, n_intents=5, iterations=100)


def zero_sender(game):
    """A sender whose command is 0 (the middle of a symmetric ctrlrange) whatever it sees."""
    params = G.init_pair(game, jax.random.PRNGKey(0))
    return jax.tree_util.tree_map(jnp.zeros_like, params.sender)


def test_disturbance_noise_moves_the_arm_but_the_energy_charges_only_the_command(test_arm):
    """With action_noise='disturbance' a zero command pays exactly zero energy, yet the arm moves
    as under the joint torques half * eps (the same draws as the command-noise game); with
    'command' the motors exert the noise and the energy charges it."""
    cfg = C.Config(**SMALL, sigma_action=0.3, action_noise="command")
    push_game = G.make_game(test_arm, cfg.replace(action_noise="disturbance"))
    cmd_game = G.make_game(test_arm, cfg)
    intents = jnp.arange(5, dtype=jnp.int32)
    key = jax.random.PRNGKey(7)
    pushed = check_jit(lambda s: G.generate(push_game, s, intents, key))(zero_sender(push_game))
    charged = check_jit(lambda s: G.generate(cmd_game, s, intents, key))(zero_sender(cmd_game))
    assert_allclose(np.asarray(pushed.energy), 0.0, atol=0.0)
    assert_allclose(np.asarray(pushed.trajectory.actuator_force), 0.0, atol=0.0)
    assert np.abs(np.asarray(pushed.trajectory.qpos)).max() > 0.05  # the disturbance moved it
    assert np.all(np.asarray(charged.energy) > 0.1)  # the command noise is charged
    # closed form of the charged energy: the motors exert half * tanh(eps) for every substep
    assert_allclose(test_arm.ctrl_low, -test_arm.ctrl_high)  # symmetric ranges: mid = 0
    half = test_arm.ctrl_high
    eps = np.asarray(0.3 * jax.random.normal(key, (5, cfg.horizon, test_arm.nu)), np.float64)
    floor = np.sum((half * np.tanh(eps)) ** 2, axis=(1, 2)) * cfg.substeps * test_arm.timestep
    assert_allclose(np.asarray(charged.energy), floor, rtol=1e-4)
    # the same eps as a joint force (half * eps) moves the arm nearly as the command does
    gap = np.abs(np.asarray(pushed.trajectory.qpos) - np.asarray(charged.trajectory.qpos)).max()
    assert gap < 0.2 * np.abs(np.asarray(pushed.trajectory.qpos)).max()


def test_the_frequency_curriculum_draws_and_masks_the_most_frequent_intents(test_arm):
    """N = 5 over 100 protocol iterations: 5 stages of 20. At step 25 (stage 2) only intents 0
    and 1 are drawn, in the ratio 2 : 1, and a receiver that would answer intent 4 can answer
    only 0 or 1; the torque curriculum and 'none' use every intent."""
    cfg = C.Config(**SMALL, intent_curriculum="frequency", energy_weight=0.0)
    game = G.make_game(test_arm, cfg)
    cond = game.condition()
    for step, k in {0: 1, 19: 1, 20: 2, 39: 2, 40: 3, 79: 4, 80: 5, 99: 5, 150: 5}.items():
        assert int(GL.active_intents(cond, step)) == k, step
    assert int(GL.active_intents(game.condition(cfg.replace(intent_curriculum="none")), 0)) == 5

    params = G.init_pair(game, jax.random.PRNGKey(1))
    last = params.receiver["layers"][-1]
    last["w"] = jnp.zeros_like(last["w"])
    last["b"] = jnp.zeros_like(last["b"]).at[4].set(100.0)  # always "intent 4"
    loss = check_jit(lambda p, c, k, cur, s: GL.pair_loss(game, p, c, k, cur, s))
    key = jax.random.PRNGKey(2)
    _, m = loss(params, cond, key, False, 25)
    drawn = ~np.isnan(np.asarray(m["energy_per_intent"]))
    assert drawn.tolist() == [True, True, False, False, False]
    assert int(m["active_intents"]) == 2
    assert_allclose(float(m["cross_entropy"]), np.log(2), rtol=1e-5)  # masked: 0 and 1 tie
    share0 = float(m["accuracy"])  # argmax of the tie is intent 0: accuracy = its share
    assert abs(share0 - 2 / 3) < 0.06
    # without the curriculum the receiver answers 4 and is confidently wrong on most episodes
    plain = game.condition(cfg.replace(intent_curriculum="none"))
    _, m = loss(params, plain, key, False, 25)
    assert np.all(~np.isnan(np.asarray(m["energy_per_intent"])))
    assert float(m["cross_entropy"]) > 50.0
    _, m = loss(params, cond, key, True, 25)  # torque curriculum: every intent, uniform
    assert int(m["active_intents"]) == 5
    assert_allclose(intent_probs(5)[:2] / intent_probs(5)[:2].sum(), [2 / 3, 1 / 3])


def test_the_rarest_first_curriculum_draws_and_masks_the_rarest_intents(test_arm):
    """intent_curriculum='rarest_first', N = 5 over 100 iterations: the same 5 stages of 20,
    on the k rarest intents. At step 25 (stage 2) only intents 3 and 4 are drawn, in the Zipf
    ratio 1/4 : 1/5 = 5 : 4, and a receiver that would answer intent 0 can answer only 3 or 4;
    at step 80 every intent is in."""
    cfg = C.Config(**SMALL, intent_curriculum="rarest_first", energy_weight=0.0)
    game = G.make_game(test_arm, cfg)
    cond = game.condition()
    windows = {0: (4, 1), 19: (4, 1), 20: (3, 2), 40: (2, 3), 79: (1, 4), 80: (0, 5), 150: (0, 5)}
    for step, window in windows.items():
        assert tuple(int(x) for x in GL.active_window(cond, step)) == window, step
    params = G.init_pair(game, jax.random.PRNGKey(1))
    last = params.receiver["layers"][-1]
    last["w"] = jnp.zeros_like(last["w"])
    last["b"] = jnp.zeros_like(last["b"]).at[0].set(100.0)  # always "intent 0"
    _, m = check_jit(lambda p, c, k: GL.pair_loss(game, p, c, k, False, 25))(
        params, cond, jax.random.PRNGKey(2)
    )
    drawn = ~np.isnan(np.asarray(m["energy_per_intent"]))
    assert drawn.tolist() == [False, False, False, True, True]
    assert int(m["active_intents"]) == 2
    assert_allclose(float(m["cross_entropy"]), np.log(2), rtol=1e-5)  # masked: 3 and 4 tie
    assert abs(float(m["accuracy"]) - 5 / 9) < 0.07  # the tie's argmax is intent 3
    # the frequency curriculum's window at the same step is intents 0 and 1
    freq = game.condition(cfg.replace(intent_curriculum="frequency"))
    assert tuple(int(x) for x in GL.active_window(freq, 25)) == (0, 2)


def test_newest_credit_moves_the_sender_only_by_the_arriving_intents_cross_entropy(test_arm):
    """curriculum_credit='newest', N = 5 over 100 iterations (stages of 20): at step 25 (the
    first half of stage 2) the sender's gradient is that of the cross-entropy of intent 1's
    episodes alone (a reference loss that zeroes the others' terms), the receiver's is what
    'all' gives; at step 35 (the stage's second half) the sender's is what 'all' gives."""
    from mjcomm.core.intents import arrival, sample_intents, training_draw
    from mjcomm.game import agents

    for step, (newest, arriving) in {
        0: (0, False),
        19: (0, False),
        20: (1, True),
        29: (1, True),
        30: (1, False),
        49: (2, True),
        50: (2, False),
        80: (4, True),
        99: (4, False),
    }.items():
        got = arrival(jnp.asarray(step), 100, 5, False)
        assert (int(got[0]), bool(got[1])) == (newest, arriving), step
    assert int(arrival(jnp.asarray(25), 100, 5, True)[0]) == 3  # rarest first: N - k

    # compiled once for both conditions and steps (they are traced arguments)
    cfg = C.Config(
        **dict(SMALL, horizon=2, substeps=1, batch_size=64),
        intent_curriculum="frequency",
        energy_weight=0.0,
    )
    newest = cfg.replace(curriculum_credit="newest")
    game = G.make_game(test_arm, cfg, [cfg, newest])
    held = game.condition(newest)
    every = game.condition()
    params = G.init_pair(game, jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(2)
    grad_fn = check_jit(jax.grad(lambda p, c, s: GL.pair_loss(game, p, c, key, False, s)[0]))

    def reference(sender):  # the draws of pair_loss, the CE of intent 1's episodes only
        ki, ka, ko = jax.random.split(key, 3)
        draw, _ = training_draw(every.probs, 2, False)
        intents = sample_intents(ki, draw, cfg.batch_size)
        episodes = G.generate(game, sender, intents, ka, every)
        obs = G.receiver_view(game, episodes, ko, every.energy_input, every.energy_unit)
        logits = GL.mask_logits(agents.receiver_logits(params.receiver, obs), 2)
        ce = GL.cross_entropy(logits, intents)
        return jnp.sum(jnp.where(intents == 1, ce, 0.0)) / cfg.batch_size

    g_held, g_all = grad_fn(params, held, 25), grad_fn(params, every, 25)
    g_ref = check_jit(jax.grad(reference))(params.sender)
    flat = lambda t: np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(t)])  # noqa: E731
    assert_allclose(flat(g_held.sender), flat(g_ref), rtol=1e-4, atol=1e-7)
    assert np.abs(flat(g_held.sender) - flat(g_all.sender)).max() > 1e-3  # intent 0 held
    assert_allclose(flat(g_held.receiver), flat(g_all.receiver), rtol=0, atol=0)
    late_held, late_all = grad_fn(params, held, 35), grad_fn(params, every, 35)
    assert_allclose(flat(late_held.sender), flat(late_all.sender), rtol=0, atol=0)


def test_balanced_weighting_draws_uniformly_and_charges_the_expected_energy_under_zipf(test_arm):
    """intent_weighting='balanced' at curriculum stage 2 of N = 5, p = (2/3, 1/3) there:
    intents 0 and 1 are drawn 1 : 1 (not 2 : 1); the penalty is lambda * (n0 * 4/3 * Phi0 +
    n1 * 2/3 * Phi1) / (B * Phi_unit), the batch's estimate of E_p[Phi]; and the cross-entropy
    reads the logits shifted by log(u_i / p_i), so a receiver whose logits tie (its posterior
    under p is 1/2, 1/2) is read as (1/3, 2/3). 'prior' is unchanged."""
    from mjcomm.core.intents import training_draw

    draw, weight = training_draw(jnp.asarray(intent_probs(5)), 2, True)
    assert_allclose(np.asarray(draw), [0.5, 0.5, 0, 0, 0], atol=1e-7)
    assert_allclose(np.asarray(weight), [4 / 3, 2 / 3, 0, 0, 0], rtol=1e-6)
    draw, weight = training_draw(jnp.asarray(intent_probs(5)), 5, False)
    assert_allclose(np.asarray(draw), intent_probs(5), rtol=1e-6)
    assert_allclose(np.asarray(weight), 1.0, rtol=1e-6)

    cfg = C.Config(**SMALL, intent_curriculum="frequency", energy_weight=2.0, sigma_action=0.3)
    game = G.make_game(test_arm, cfg.replace(intent_weighting="balanced"))
    params = G.init_pair(game, jax.random.PRNGKey(1))
    last = params.receiver["layers"][-1]
    last["w"] = jnp.zeros_like(last["w"])
    last["b"] = jnp.zeros_like(last["b"])  # logits tie
    loss = check_jit(lambda p, c, k: GL.pair_loss(game, p, c, k, False, 25))
    key = jax.random.PRNGKey(3)
    total, m = loss(params, game.condition(), key)
    share1 = float(m["accuracy"])  # the shifted logits favour intent 1: accuracy = its share
    assert abs(share1 - 0.5) < 0.07  # 512 draws, 1 : 1
    ce = (1 - share1) * np.log(3) + share1 * np.log(3 / 2)
    assert_allclose(float(m["cross_entropy"]), ce, rtol=1e-5)
    phi = np.asarray(m["energy_per_intent"], np.float64)[:2]
    assert np.all(phi > 0)
    expected = (1 - share1) * 4 / 3 * phi[0] + share1 * 2 / 3 * phi[1]
    penalty = float(total) - float(m["cross_entropy"])
    assert_allclose(penalty, 2.0 * expected / float(game.condition().energy_unit), rtol=1e-4)
    # the same draws under 'prior' come 2 : 1, the tie reads 1/2, 1/2 and the penalty is
    # lambda * mean(Phi) / Phi_unit
    prior = G.make_game(test_arm, cfg)
    total, m = check_jit(lambda p, c, k: GL.pair_loss(prior, p, c, k, False, 25))(
        params, prior.condition(), key
    )
    assert abs(float(m["accuracy"]) - 2 / 3) < 0.07  # argmax of the tie is intent 0
    assert_allclose(float(m["cross_entropy"]), np.log(2), rtol=1e-5)
    unit = float(prior.condition().energy_unit)
    penalty = float(total) - float(m["cross_entropy"])
    # float32: the penalty is the total less a cross-entropy 500 times its size
    assert_allclose(penalty, 2.0 * float(m["energy"]) / unit, rtol=1e-4)


def test_other_play_episodes_are_the_mirror_images_of_the_senders_own(arm):
    """other_play='mirror': a training episode whose sender acts as mirror image g moves the
    arm exactly as g maps the episode of the sender itself from the same noise when the noise
    is mirrored too; here without noise (sigma_a = 0): qpos and qvel map by g, Phi is equal.
    The draws: uniform over the 4 images for a pair with other-play, the identity for one
    without, and none at all for a game where no run plays it."""
    cfg = C.Config(**SMALL, sigma_action=0.0, other_play="mirror")
    game = G.make_game(arm, cfg)
    assert game.mirrors and not G.make_game(arm, cfg.replace(other_play="none")).mirrors
    params = G.init_pair(game, jax.random.PRNGKey(5))
    intents = jnp.arange(5, dtype=jnp.int32)
    key = jax.random.PRNGKey(6)
    signs = jnp.asarray(arm.mirror_signs(), jnp.float32)
    own = check_jit(lambda s: G.generate(game, s, intents, key))(params.sender)
    assert np.abs(np.asarray(own.trajectory.qpos)).max() > 0.01  # it moves
    mirrored = check_jit(lambda s, m: G.generate(game, s, intents, key, mirrors=m))
    for g in range(4):
        image = mirrored(params.sender, jnp.broadcast_to(signs[g], (5, arm.nv)))
        s = np.asarray(signs[g])
        assert_allclose(
            np.asarray(image.trajectory.qpos), np.asarray(own.trajectory.qpos) * s, atol=2e-5
        )
        assert_allclose(np.asarray(image.energy), np.asarray(own.energy), rtol=1e-4)
        # what a mirror-invariant receiver reads of them (noise-free) is the same; the paper's
        # view tells the images apart
        for view, same in (("mirror_invariant", True), ("positions_rotations", g == 0)):
            seen = G.make_game(arm, cfg.replace(view=view, sigma_pos=0.0, sigma_rot=0.0))
            a, b = (np.asarray(G.observe(seen, e, key, "trajectory")) for e in (image, own))
            assert np.allclose(a, b, atol=1e-4) == same, (view, g)
    drawn = G.training_mirrors(game, game.condition(), jax.random.PRNGKey(0), 4000)
    rows = np.asarray(drawn)
    counts = [np.sum(np.all(rows == np.asarray(signs[g]), axis=1)) for g in range(4)]
    assert sum(counts) == 4000 and min(counts) > 900
    plain = game.condition(cfg.replace(other_play="none"))
    assert np.all(np.asarray(G.training_mirrors(game, plain, jax.random.PRNGKey(0), 8)) == 1)
    assert (
        G.training_mirrors(
            G.make_game(arm, cfg.replace(other_play="none")), plain, jax.random.PRNGKey(0), 8
        )
        is None
    )


@pytest.mark.parametrize(
    "change, message",
    [
        ({"action_noise": "motor"}, "action_noise='motor': use one of"),
        ({"intent_curriculum": "alphabetical"}, "intent_curriculum='alphabetical': use one of"),
        ({"intent_weighting": "inverse"}, "intent_weighting='inverse': use one of"),
        ({"other_play": "rotations"}, "other_play='rotations': use one of"),
        ({"curriculum_credit": "oldest"}, "curriculum_credit='oldest': use one of"),
        ({"curriculum_credit": "newest"}, "with intent_curriculum='none': a newest intent"),
        (
            {"start_pose": "raised", "other_play": "mirror"},
            "start_pose='raised' with other_play='mirror': a held pose has no mirror image",
        ),
        ({"energy_anneal_from": -0.1}, r"energy_anneal_from=-0.1: must be a finite number >= 0"),
        ({"energy_anneal_fraction": 0.0}, r"energy_anneal_fraction=0.0: must be in \(0, 1\]"),
        ({"energy_anneal_fraction": 1.5}, r"energy_anneal_fraction=1.5: must be in \(0, 1\]"),
        (
            {"energy_anneal_from": 0.01},
            "energy_anneal_from=0.01 with energy_weight=0: a geometric schedule needs",
        ),
    ],
)
def test_bad_noise_or_curriculum_names_the_value(change, message):
    with pytest.raises(C.ConfigError, match=message):
        C.from_dict(change)


def test_a_zero_command_holds_the_start_pose_and_its_energy_is_odd_in_the_gesture(arm):
    """start_pose='raised': every episode starts still at the keyframe and a zero command
    exerts the holding torque h, so the arm stays (C MuJoCo's balance of gravity) and
    Phi = T k dt |h|^2; a constant command +-a on top exerts squash(unsquash(h) +- a), and Phi
    is that closed form, different for +a and -a (odd about the pose, even about rest)."""
    cfg = C.Config(**SMALL, start_pose="raised", sigma_action=0.0)
    game = G.make_game(arm, cfg)
    qpos, hold = arm.start_pose("raised")
    intents = jnp.arange(2, dtype=jnp.int32)
    key = jax.random.PRNGKey(3)
    seconds = cfg.horizon * cfg.substeps * arm.timestep
    # one program: the policy's command u is an argument
    run = check_jit(lambda u: G.generate(game, None, intents, key, policy=lambda s, obs: u))
    held = run(jnp.zeros(arm.nu))
    assert np.abs(np.asarray(held.trajectory.qpos) - qpos).max() < 1e-5
    assert_allclose(np.asarray(held.energy), seconds * np.sum(hold**2), rtol=1e-5)
    a = np.linspace(-0.3, 0.3, arm.nu).astype(np.float32)
    low, high = arm.ctrl_low, arm.ctrl_high
    phis = []
    for sign in (1.0, -1.0):
        ep = run(jnp.asarray(sign * a))
        tau = 0.5 * (high + low) + 0.5 * (high - low) * np.tanh(np.arctanh(hold / high) + sign * a)
        assert_allclose(np.asarray(ep.trajectory.actuator_force)[0, 0, 0], tau, rtol=1e-5)
        assert_allclose(np.asarray(ep.energy), seconds * np.sum(tau**2), rtol=1e-5)
        phis.append(float(ep.energy[0]))
    assert abs(phis[0] - phis[1]) > 0.1 * seconds
    rest = G.make_game(arm, cfg.replace(start_pose="rest"))
    assert G.command_bias(rest) is None
    assert_allclose(np.asarray(G.start_state(rest)[0]), arm.mj_model.qpos0, atol=0)


def test_mirror_invariant_view_by_hand():
    """Reach, height, |rot_xy|, |rot_z| of hand-built bodies, unchanged by a reflection and a
    quarter turn about the vertical axis through (1, -1)."""
    pos = jnp.asarray([[1.0 + 3.0, -1.0 + 4.0, 2.0]])  # 5 m from the axis, 2 m high
    rot = jnp.asarray([[0.3, 0.4, -0.5]])
    axis = jnp.asarray([1.0, -1.0])
    want = np.array([[5.0, 2.0, 0.5, 0.5]])
    assert_allclose(np.asarray(G.mirror_invariant_view(pos, rot, axis)), want, rtol=1e-6)
    reflected = (jnp.asarray([[1.0 - 3.0, 3.0, 2.0]]), jnp.asarray([[0.3, -0.4, 0.5]]))
    turned = (jnp.asarray([[1.0 - 4.0, -1.0 + 3.0, 2.0]]), jnp.asarray([[-0.4, 0.3, -0.5]]))
    for p, r in (reflected, turned):
        assert_allclose(np.asarray(G.mirror_invariant_view(p, r, axis)), want, rtol=1e-6)
    # the norm has a finite gradient at the axis itself
    grad = jax.grad(lambda p: G.mirror_invariant_view(p, rot, axis).sum())(
        jnp.asarray([[1.0, -1.0, 2.0]])
    )
    assert np.all(np.isfinite(np.asarray(grad)))


def test_the_energy_schedule_is_geometric_from_its_start_to_lambda_then_flat():
    """lambda from 0.01 to 0.1 over the first half of 100 protocol steps: 0.01 at step 0 (and
    in the torque curriculum before it), 0.01 * 10 ** (25 / 50) at step 25, 0.1 from step 50 on;
    with energy_anneal_from = 0 lambda is energy_weight at every step, exactly."""
    cfg = C.Config(n_intents=3, iterations=100, energy_weight=0.1, energy_anneal_from=0.01)
    cond = G.make_condition(cfg, 3, 1.0)
    at = check_jit(GL.energy_weight_at)
    got = [float(at(cond, s)) for s in (-5, 0, 10, 25, 50, 80, 200)]
    want = [0.01, 0.01, 0.01 * 10**0.2, 0.01 * 10**0.5, 0.1, 0.1, 0.1]
    assert_allclose(got, want, rtol=1e-6)
    quarter = G.make_condition(cfg.replace(energy_anneal_fraction=0.25), 3, 1.0)
    assert_allclose(float(at(quarter, 25)), 0.1, rtol=1e-6)  # done after 25 of 100 steps
    down = G.make_condition(cfg.replace(energy_anneal_from=1.0), 3, 1.0)  # a decay works too
    assert_allclose(float(at(down, 25)), 10**-0.5, rtol=1e-6)
    flat = G.make_condition(cfg.replace(energy_anneal_from=0.0, energy_weight=0.37), 3, 1.0)
    assert [float(at(flat, s)) for s in (0, 30, 99)] == [float(np.float32(0.37))] * 3


def test_the_loss_charges_the_scheduled_lambda(test_arm):
    """pair_loss of an annealed pair at protocol step s is pair_loss of the same pair with
    lambda fixed at the schedule's value for s: the same draws, the penalty lambda_s * mean(Phi)
    / Phi_unit, so the schedule reaches training through the loss and nowhere else."""
    cfg = C.Config(**SMALL, energy_weight=0.5, energy_anneal_from=0.005, sigma_action=0.3)
    game = G.make_game(test_arm, cfg)
    params = G.init_pair(game, jax.random.PRNGKey(1))
    params = params._replace(sender=jax.tree_util.tree_map(lambda x: 3 * x, params.sender))
    loss = check_jit(lambda p, c, k, s: GL.pair_loss(game, p, c, k, False, s))
    key = jax.random.PRNGKey(4)
    annealed = game.condition()
    unit = float(annealed.energy_unit)
    for step in (0, 20, 50):
        lam = 0.005 * 100 ** min(1.0, step / 50)
        fixed = annealed._replace(
            energy_weight=jnp.float32(lam), energy_anneal_from=jnp.float32(0.0)
        )
        total, m = loss(params, annealed, key, step)
        want, m_fixed = loss(params, fixed, key, step)
        assert_allclose(float(total), float(want), rtol=1e-6)
        assert_allclose(float(m["energy"]), float(m_fixed["energy"]), rtol=1e-6)
        penalty = float(total) - float(m["cross_entropy"])
        assert_allclose(penalty, lam * float(m["energy"]) / unit, rtol=1e-3, atol=1e-7)
    first, _ = loss(params, annealed, key, 0)
    last, _ = loss(params, annealed, key, 50)
    assert float(last) > float(first)  # lambda rose 100-fold over the same episodes
