"""The price of a visible message (mjcomm.physics.price) against closed forms and the game's
rollouts."""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.core import config as C
from mjcomm.core.intents import intent_probs
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.physics import price as P
from mjcomm.physics.arm import load_arm, rollout_torques
from mjcomm.physics.energy import energy, energy_scale

from .conftest import check_jit

ARM1 = Path(__file__).resolve().parent / "assets" / "arm1.xml"


def test_cheapest_gestures_match_the_closed_form_of_independent_channels():
    """G = diag(g), torque noise std s: each direction is one channel with d'^2 = g^2 u^2 /
    (1 + g^2 s^2), so Phi = d'^2 e (1 + g^2 s^2) / g^2; sorted cheapest first, and the same
    after rotating view and torque space by orthogonal matrices when s is isotropic."""
    g = np.array([0.5, 4.0, 2.0, 0.1])
    e, dprime = 0.12, 3.0
    s = np.full(4, 0.7)
    expected = np.sort(dprime**2 * e * (1 + g**2 * s**2) / g**2)
    assert_allclose(P.cheapest_gestures(np.diag(g), s, e, dprime), expected, rtol=1e-12)
    # without action noise: Phi = d'^2 e / g^2
    assert_allclose(
        P.cheapest_gestures(np.diag(g), 0 * s, e, dprime), np.sort(dprime**2 * e / g**2)
    )
    rng = np.random.default_rng(0)
    u, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    v, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    rotated = u[:, :4] @ np.diag(g) @ v.T
    assert_allclose(P.cheapest_gestures(rotated, s, e, dprime), expected, rtol=1e-9)
    # a channel the view cannot see costs infinitely much
    assert np.isinf(P.cheapest_gestures(np.diag([1.0, 0.0]), np.zeros(2), e, dprime)[-1])


def test_action_noise_caps_the_separation_at_one_over_its_std():
    """However strong a channel's gain, the motion the action noise causes grows with it: the
    price tends to d'^2 e s^2 (the gesture must beat the noise it rides on)."""
    phi = P.cheapest_gestures(np.diag([1e6]), np.array([0.3]), 0.12, 3.0)[0]
    assert_allclose(phi, 9 * 0.12 * 0.09, rtol=1e-6)


def test_the_view_gain_is_the_games_own_view_of_a_small_gesture(arm):
    """The C MuJoCo view that the price linearises, over the noise stds, is the MJX game's
    noise-free view, channel for channel, for both views (the same noise draws cancel in the
    difference from rest), and G u
    (float64 central differences) predicts it for a small held torque sequence: the price is
    computed on the very view the receivers read (arm4: its bodies' positions move)."""
    T, k, sp, sr = 2, 2, 0.5, 0.25
    u = 0.3 * np.random.default_rng(1).normal(size=(T, arm.nu))
    half = 0.5 * (arm.ctrl_high - arm.ctrl_low)
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    scale = np.asarray([sp] * 3 + [sr] * 3)
    for view in P.LINEAR_VIEWS:
        cfg = C.Config(horizon=T, substeps=k, sigma_pos=sp, sigma_rot=sr, view=view)
        game = G.make_game(arm, cfg)
        gain = P.view_gain(arm, T, k, sp, sr, view)
        assert gain.shape == (game.observation_size("trajectory"), T * arm.nu)

        def held(torques, game=game):
            """The game's view of ``torques`` (T, nu) held, one episode, fixed noise draws."""
            table = jnp.arctanh(jnp.asarray(torques / half, jnp.float32))

            def policy(_params, obs):
                return table[jnp.round(obs[arm.nq + arm.nv] * T).astype(jnp.int32)]

            noise = G.ActionNoise(jnp.zeros((1, T, arm.nu)), None)
            ep = G.play(game, None, jnp.zeros((1,), jnp.int32), noise, policy)
            return np.asarray(G.observe(game, ep, jax.random.key(0), "trajectory")[0])

        chans = slice(0, 6) if view == "positions_rotations" else slice(0, 3)
        units = np.tile(scale[chans], T * arm.n_joints)  # the game's view is in metres, radians
        mjx_diff = (held(u) - held(0 * u)) / units
        full = P.noise_free_view(m, d, u, k, arm.joint_body_ids, scale)[..., chans]
        rest = P.noise_free_view(m, d, 0 * u, k, arm.joint_body_ids, scale)[..., chans]
        c_diff = (full - rest).ravel()
        assert np.abs(c_diff).max() > 1e-3  # the gesture is seen
        assert_allclose(mjx_diff, c_diff, atol=2e-4 * np.abs(c_diff).max() + 1e-5)
        assert_allclose(gain @ u.ravel(), c_diff, atol=2e-2 * np.abs(c_diff).max())


def test_the_cheapest_direction_reaches_dprime_3_in_the_full_model(arm):
    """On arm4 with observation noise alone, the gesture along the cheapest direction scaled to
    Phi_1 reaches d' = 3 from rest in the nonlinear C MuJoCo model, and costs Phi_1."""
    T, k = 5, 6
    gain = P.view_gain(arm, T, k, 0.6096, 0.4)
    _, s, vt = np.linalg.svd(gain, full_matrices=False)
    price = P.message_price(arm, T, k, 0.6096, 0.4, 0.0)
    k_dt = k * arm.timestep
    u = vt[0] * np.sqrt(price.energy / k_dt)
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    scale = np.asarray([0.6096] * 3 + [0.4] * 3)
    full = P.noise_free_view(m, d, u.reshape(T, -1), k, arm.joint_body_ids, scale)
    rest = P.noise_free_view(m, d, 0 * u.reshape(T, -1), k, arm.joint_body_ids, scale)
    assert_allclose(np.linalg.norm(full - rest), 3.0, rtol=1e-2)
    assert_allclose(np.sum(u**2) * k_dt, price.energy, rtol=1e-9)
    assert_allclose(price.energy, 3.0**2 * k_dt / s[0] ** 2, rtol=1e-9)


def test_the_pairing_bound_by_hand():
    """Zipf N = 5 (p ~ 1, 1/2, ..., 1/5): rest holds intent 0, levels {1, 2} and {3, 4}; the
    observer is right on intents 0, 1, 3: (1 + 1/2 + 1/4) / (137/60). Uniform N = 4: levels
    {0}, {1, 2}, {3}: 3/4. N = 2: each intent on a level of its own: 1."""
    assert_allclose(P.pairing_bound(intent_probs(5, "zipf", 1.0)), 1.75 / (137 / 60))
    assert_allclose(P.pairing_bound(intent_probs(4, "uniform", 1.0)), 0.75)
    assert_allclose(P.pairing_bound(intent_probs(2, "zipf", 1.0)), 1.0)
    with pytest.raises(ValueError, match="descending"):
        P.pairing_bound(np.array([0.2, 0.8]))


def test_the_visible_unit_prices_the_penalty_and_the_energy_view():
    """energy_unit='visible': each pair's unit is the message price of its own rules (sigma_a is
    a condition), pair_loss adds lambda * mean(Phi) / that unit, and energy receivers read Phi
    in it; 'full_torque' keeps full torque for the episode."""
    arm = load_arm(ARM1)
    base = dict(
        horizon=2,
        substeps=2,
        hidden_size=8,
        batch_size=16,
        n_intents=2,
        arm=str(ARM1),
        energy_weight=0.7,
        action_noise="disturbance",
    )
    cfg = C.Config(**base, energy_unit="visible")
    game = G.make_game(arm, cfg)
    price = P.message_price(arm, 2, 2, cfg.sigma_pos, cfg.sigma_rot, cfg.sigma_action)
    assert_allclose(game.energy_unit, price.energy, rtol=1e-12)
    assert_allclose(float(game.condition().energy_unit), price.energy, rtol=1e-6)
    other = cfg.replace(sigma_action=0.05)
    assert float(game.condition(other).energy_unit) < price.energy
    full = game.condition(cfg.replace(energy_unit="full_torque"))
    assert_allclose(float(full.energy_unit), energy_scale(arm, 2, 2), rtol=1e-6)
    params = G.init_pair(game, jax.random.key(3))
    for cond in (game.condition(), full):
        loss, metrics = check_jit(lambda p, c: GL.pair_loss(game, p, c, jax.random.key(4)))(
            params, cond
        )
        penalty = 0.7 * float(metrics["energy"]) / float(cond.energy_unit)
        ce = float(metrics["cross_entropy"])
        assert_allclose(float(loss) - ce, penalty, rtol=1e-4, atol=1e-6)
        assert penalty > 0
        episodes = G.Episodes(None, None, jnp.array([2.0 * float(cond.energy_unit)]))
        view = G.observe(game, episodes, None, "energy", cond.energy_unit)
        assert_allclose(np.asarray(view), [[2.0]], rtol=1e-6)


def test_the_mirror_invariant_view_is_priced_in_the_papers_views_unit():
    """It has no linear gain at rest (view_gain refuses it) and is priced as the paper's view."""
    arm = load_arm(ARM1)
    with pytest.raises(ValueError, match="no linear gain"):
        P.view_gain(arm, 2, 2, 0.3, 0.4, "mirror_invariant")
    paper, invariant = (
        P.message_price(arm, 2, 2, 0.3, 0.4, 0.1, view)
        for view in ("positions_rotations", "mirror_invariant")
    )
    assert invariant.energy == paper.energy and np.isfinite(paper.energy)


def test_bad_rules_are_refused_with_the_fix():
    with pytest.raises(C.ConfigError, match="energy_kind='work'.*'torque_sq' and 'kinematic'"):
        C.from_dict({"energy_unit": "visible", "energy_kind": "work"})
    C.from_dict({"energy_unit": "visible", "energy_kind": "kinematic"})
    with pytest.raises(C.ConfigError, match="sigma_rot=0"):
        C.from_dict({"energy_unit": "visible", "sigma_rot": 0})
    C.from_dict({"energy_unit": "visible", "sigma_rot": 0, "view": "positions"})  # unused there
    with pytest.raises(C.ConfigError, match="sigma_rot=0"):  # the invariant view reads rotations
        C.from_dict({"energy_unit": "visible", "sigma_rot": 0, "view": "mirror_invariant"})
    with pytest.raises(C.ConfigError, match="negative_torque_cost=0.0: must be > 0"):
        C.from_dict({"negative_torque_cost": 0})
    with pytest.raises(C.ConfigError, match="negative_torque_cost=2.0 with energy_kind='work'"):
        C.from_dict({"negative_torque_cost": 2.0, "energy_kind": "work"})
    with pytest.raises(C.ConfigError, match="view='camera'"):
        C.from_dict({"view": "camera"})
    # every view is priced, and linear views price themselves
    assert set(P.PRICE_VIEW) == set(P.VIEWS) and set(P.LINEAR_VIEWS) <= set(P.VIEWS)
    assert all(P.PRICE_VIEW[v] == v for v in P.LINEAR_VIEWS)


def test_a_half_turn_about_the_vertical_pairs_every_gesture_with_one_of_equal_price(arm):
    """Gravity does not break the tie: on arm4 (hanging, symmetric links) the torques u' that
    flip every x and y hinge's torque and keep the z hinges' are u seen after a half turn about
    the vertical axis, in the full nonlinear C MuJoCo model: the same energy, the same
    distance from rest in the view (positions (x, y, z) -> (-x, -y, z)), and a different view,
    so an energy observer cannot tell the two apart while a receiver can."""
    T, k = 5, 6
    names = [
        mujoco.mj_id2name(arm.mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(arm.nu)
    ]
    flip = np.array([-1.0 if n.endswith(("_x", "_y")) else 1.0 for n in names])
    u = np.random.default_rng(2).uniform(-1, 1, size=(T, arm.nu)) * arm.ctrl_high
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    ones = np.ones(6)
    view = P.noise_free_view(m, d, u, k, arm.joint_body_ids, ones)
    mirrored = P.noise_free_view(m, d, u * flip, k, arm.joint_body_ids, ones)
    rest = P.noise_free_view(m, d, 0 * u, k, arm.joint_body_ids, ones)
    half_turn = np.array([-1.0, -1.0, 1.0])
    assert_allclose(mirrored[..., :3], view[..., :3] * half_turn, atol=1e-9)
    assert_allclose(
        np.linalg.norm(mirrored[..., :3] - rest[..., :3]),
        np.linalg.norm(view[..., :3] - rest[..., :3]),
        rtol=1e-9,
    )
    assert np.abs(mirrored[..., :3] - view[..., :3]).max() > 0.1  # a different gesture
    assert_allclose(np.sum((u * flip) ** 2), np.sum(u**2))  # torque_sq: the same energy


def test_the_cheap_channels_recipe_reports_the_library_price(tmp_path):
    """eval/cheap_channels.py on the test arm: its table's price is mjcomm.physics.price's for each
    view, its energy term is lambda * price / full torque, and an existing --out is refused."""
    import importlib.util
    import json

    from .conftest import REPO

    spec = importlib.util.spec_from_file_location(
        "cheap_channels", REPO / "eval" / "cheap_channels.py"
    )
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    out = tmp_path / "cc"
    recipe.main(["--out", str(out), "--arms", str(ARM1), "--episodes", "2"])
    result = json.loads((out / "cheap_channels.json").read_text())
    arm = load_arm(ARM1)
    cfg = C.Config()
    rows = {row["view"]: row for row in result["variants"] if row["energy_kind"] == "torque_sq"}
    kinematic = [row for row in result["variants"] if row["energy_kind"] == "kinematic"]
    assert [row["view"] for row in kinematic] == list(P.LINEAR_VIEWS)
    price = P.message_price(
        arm, cfg.horizon, cfg.substeps, cfg.sigma_pos, cfg.sigma_rot, cfg.sigma_action
    )
    row = rows["positions_rotations"]
    assert_allclose(row["price"], price.energy, rtol=1e-12)
    unit = energy_scale(arm, cfg.horizon, cfg.substeps)
    assert_allclose(row["nats_at_paper_lambda"], 0.5 * price.energy / unit, rtol=1e-12)
    # the test arm's one joint sits on the mount: positions show nothing, no price (not inf)
    assert rows["positions"]["price"] is None
    assert_allclose(
        kinematic[0]["price"],
        P.message_price(
            arm,
            cfg.horizon,
            cfg.substeps,
            cfg.sigma_pos,
            cfg.sigma_rot,
            cfg.sigma_action,
            energy_kind="kinematic",
        ).energy,
        rtol=1e-12,
    )
    table = (out / "table.md").read_text()
    assert table.startswith("The price of a visible message") and "none visible" in table
    game = G.make_game(arm, C.Config(arm=str(ARM1)))
    with pytest.raises(C.ConfigError, match="no gesture of this arm moves what that view shows"):
        game.condition(C.Config(arm=str(ARM1), view="positions", energy_unit="visible"))
    with pytest.raises(SystemExit, match="exists"):
        recipe.main(["--out", str(out), "--arms", str(ARM1)])


def test_the_energy_metric_is_the_games_energy_of_a_small_gesture(arm):
    """Phi(u) = u^T E u: E is k dt I for ``torque_sq`` (a closed form), and for ``kinematic``
    E (C MuJoCo central differences) predicts the MJX game's kinematic energy of a small held
    torque sequence from rest; a sixth of that sequence costs a 36th (the form is quadratic).
    Under the kinematic energy the cheapest visible gesture is still an axial twist, far cheaper
    against full torque than under ``torque_sq``."""
    T, k = 2, 2
    assert_allclose(P.energy_metric(arm, T, k), k * arm.timestep * np.eye(T * arm.nu))
    e = P.energy_metric(arm, T, k, "kinematic")
    assert e.shape == (T * arm.nu, T * arm.nu)
    assert np.all(np.linalg.eigvalsh(e) > 0)
    u = 0.05 * np.random.default_rng(4).normal(size=(T, arm.nu))

    def phi(torques):
        traj = rollout_torques(arm, torques, k)
        return energy(traj, arm.timestep, "kinematic", arm.dof_inertia)

    phi = check_jit(phi)
    predicted = u.ravel() @ e @ u.ravel()
    assert_allclose(float(phi(jnp.asarray(u, jnp.float32))), predicted, rtol=2e-2)
    assert_allclose(float(phi(jnp.asarray(u / 6, jnp.float32))), predicted / 36, rtol=2e-2)
    with pytest.raises(ValueError, match="'work' is not a quadratic form"):
        P.energy_metric(arm, T, k, "work")
    sq = P.message_price(arm, T, k, 0.6096, 0.4, 0.3)
    kin = P.message_price(arm, T, k, 0.6096, 0.4, 0.3, energy_kind="kinematic")
    ratio_sq = sq.energy / energy_scale(arm, T, k)
    ratio_kin = kin.energy / energy_scale(arm, T, k, "kinematic")
    assert ratio_kin < ratio_sq
