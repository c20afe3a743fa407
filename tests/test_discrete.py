"""The discrete-channel domain: exact losses, the optimal protocol, SP/CP on known populations."""

import json
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.core.intents import intent_probs
from mjcomm.game import discrete as D

BIG = 30.0  # logits this far apart make a policy deterministic to ~1e-13


def deterministic(mapping, n_cols):
    """Logits of a deterministic policy: row r picks column mapping[r]."""
    logits = np.zeros((len(mapping), n_cols))
    logits[np.arange(len(mapping)), mapping] = BIG
    return jnp.asarray(logits)


def test_task_energies():
    assert_allclose(D.task_energies(1), np.arange(1, 11))
    e2 = D.task_energies(2)
    assert e2.shape == (17,) and np.sum(e2 == e2.min()) == 1
    assert [int(np.sum(e2 == v)) for v in (2, 3, 4, 5)] == [4, 4, 4, 4]


def test_expected_loss_on_hand_written_policies():
    probs = jnp.asarray([0.75, 0.25])
    energies = jnp.asarray([1.0, 2.0, 3.0])
    # sender: intent 0 -> action 0 or 1 with 1/2 each; intent 1 -> action 2
    sender = jnp.log(jnp.asarray([[0.5, 0.5, 1e-30], [1e-30, 1e-30, 1.0]]))
    # receiver: action 0 -> intent 0 w.p. 0.8; action 1 -> 0.6; action 2 -> intent 1 w.p. 0.9
    receiver = jnp.log(jnp.asarray([[0.8, 0.2], [0.6, 0.4], [0.1, 0.9]]))
    pair = D.DiscretePair(sender, receiver)
    ce = 0.75 * (0.5 * -np.log(0.8) + 0.5 * -np.log(0.6)) + 0.25 * -np.log(0.9)
    energy = 0.75 * (0.5 * 1 + 0.5 * 2) + 0.25 * 3
    assert_allclose(float(D.expected_loss(pair, probs, energies, 0.0)), ce, rtol=1e-6)
    assert_allclose(
        float(D.expected_loss(pair, probs, energies, 0.3)), ce + 0.3 * energy, rtol=1e-6
    )
    acc = 0.75 * (0.5 * 0.8 + 0.5 * 0.6) + 0.25 * 0.9
    assert_allclose(float(D.accuracy(sender, receiver, probs)), acc, rtol=1e-6)


def test_optimal_protocol_by_construction():
    e1 = D.task_energies(1)
    assert D.optimal_protocol(e1, 5).tolist() == [0, 1, 2, 3, 4]
    assert D.matches_optimal(deterministic([0, 1, 2, 3, 4], 10), e1)
    assert not D.matches_optimal(deterministic([1, 0, 2, 3, 4], 10), e1)
    assert not D.matches_optimal(deterministic([0, 0, 2, 3, 4], 10), e1)
    e2 = D.task_energies(2)
    # any permutation of intents 1..4 over the four level-2 actions is optimal in Task 2
    assert D.matches_optimal(deterministic([0, 3, 1, 4, 2], 17), e2)
    assert not D.matches_optimal(deterministic([0, 1, 2, 3, 5], 17), e2)


def test_cp_equals_sp_when_pairs_share_a_protocol():
    probs = jnp.asarray(intent_probs(5))
    mapping = [0, 1, 2, 3, 4]
    s = deterministic(mapping, 10)
    r = deterministic([0, 1, 2, 3, 4] + [0] * 5, 5)
    pop = D.DiscretePair(jnp.stack([s] * 4), jnp.stack([r] * 4))
    stats = D.sp_cp(np.asarray(D.accuracy_matrix(pop, probs)))
    assert_allclose(stats["sp_mean"], 1.0, atol=1e-6)
    assert_allclose(stats["cp_mean"], stats["sp_mean"], atol=1e-6)


def test_cp_is_low_for_permuted_protocols():
    """Two pairs with cyclically shifted protocols understand themselves perfectly and each
    other never: SP 1, CP 0."""
    probs = jnp.asarray(intent_probs(5))
    senders, receivers = [], []
    for shift in (0, 1):
        mapping = [(i + shift) % 5 for i in range(5)]
        senders.append(deterministic(mapping, 10))
        inverse = [0] * 10
        for intent, action in enumerate(mapping):
            inverse[action] = intent
        receivers.append(deterministic(inverse, 5))
    pop = D.DiscretePair(jnp.stack(senders), jnp.stack(receivers))
    stats = D.sp_cp(np.asarray(D.accuracy_matrix(pop, probs)))
    assert_allclose(stats["sp_mean"], 1.0, atol=1e-6)
    assert_allclose(stats["cp_mean"], 0.0, atol=1e-6)


def test_cli_writes_results_and_figures(tmp_path):
    out = tmp_path / "d1"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mjcomm",
            "discrete",
            "--task",
            "1",
            "--out",
            str(out),
            "--seeds",
            "2",
            "--iterations",
            "500",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "paper" in proc.stdout and "0.58" in proc.stdout
    result = json.loads((out / "discrete.json").read_text())
    assert set(result["conditions"]) == {"zipf", "zipf_energy"}
    c = result["conditions"]["zipf"]
    assert len(c["per_seed"]) == 2 and np.asarray(c["per_seed"][0]["matrix"]).shape == (5, 5)
    assert np.asarray(c["seed0"]["sender_policy"]).shape == (5, 5, 10)
    assert result["majority_baseline"] == pytest.approx(60 / 137)
    for name in ("discrete_zipf.png", "discrete_zipf_energy.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_bad_task_is_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "mjcomm", "discrete", "--task", "3", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "mjcomm: error: --task 3: use 1 or 2"
    assert not (tmp_path / "x").exists()


def test_frequency_curriculum_stages_draw_and_mask_the_most_frequent_intents():
    """N = 5 over 100 iterations: 5 stages of 20; stage k draws intents 0..k-1 only, with the
    Zipf probabilities renormalised over them, and the receiver's softmax covers only them."""
    cfg = D.DiscreteConfig(n_intents=5, iterations=100, intent_curriculum="frequency")
    probs = jnp.asarray(intent_probs(5, "zipf", 1.0))
    expected_k = {0: 1, 19: 1, 20: 2, 39: 2, 40: 3, 79: 4, 80: 5, 99: 5, 150: 5}
    for t, k in expected_k.items():
        assert int(D.stage_intents(cfg, jnp.asarray(t))[1]) == k, t
    p2 = np.asarray(D.staged_probs(probs, jnp.asarray(2)))
    assert_allclose(p2, [2 / 3, 1 / 3, 0, 0, 0], rtol=1e-6)  # 1 : 1/2, renormalised
    assert int(D.stage_intents(D.DiscreteConfig(n_intents=5), jnp.asarray(0))[1]) == 5  # "none"
    # masked: a receiver that would put all its mass on intent 4 may only choose among 0, 1
    energies = jnp.asarray(D.task_energies(1))
    sender = deterministic([0, 1, 2, 3, 4], 10)
    receiver = jnp.zeros((10, 5)).at[:, 4].set(BIG)
    pair = D.DiscretePair(sender, receiver)
    loss = float(D.expected_loss(pair, jnp.asarray(p2), energies, 0.0, jnp.asarray(2)))
    assert_allclose(loss, np.log(2), rtol=1e-5)  # uniform over the two active intents
    with pytest.raises(ValueError, match="intent-curriculum"):
        D.validate(D.DiscreteConfig(intent_curriculum="alphabetical"))


def test_rarest_first_curriculum_stages_draw_and_mask_the_rarest_intents():
    """The same stages on the k rarest intents: stage 2 of N = 5 draws intents 3 and 4 in the
    Zipf ratio 1/4 : 1/5, renormalised to 5/9 : 4/9, and the receiver chooses only among them."""
    cfg = D.DiscreteConfig(n_intents=5, iterations=100, intent_curriculum="rarest_first")
    for t, window in {0: (4, 1), 20: (3, 2), 80: (0, 5)}.items():
        assert tuple(int(x) for x in D.stage_intents(cfg, jnp.asarray(t))) == window, t
    probs = jnp.asarray(intent_probs(5, "zipf", 1.0))
    p2 = np.asarray(D.staged_probs(probs, jnp.asarray(2), jnp.asarray(3)))
    assert_allclose(p2, [0, 0, 0, 5 / 9, 4 / 9], rtol=1e-6)
    energies = jnp.asarray(D.task_energies(1))
    pair = D.DiscretePair(deterministic([0, 1, 2, 3, 4], 10), jnp.zeros((10, 5)).at[:, 0].set(BIG))
    loss = float(D.expected_loss(pair, jnp.asarray(p2), energies, 0.0, 2, 3))
    assert_allclose(loss, np.log(2), rtol=1e-5)  # uniform over the two active intents


def test_frequency_curriculum_beats_plain_training_in_cross_play():
    """Task 1, 2 seeds x 3 pairs, 1000 steps, Zipf + energy: independently trained pairs
    understand each other far better when intents enter in order of frequency."""
    small = dict(task=1, seeds=2, pairs=3, iterations=1000)
    plain = D.run_experiment(D.DiscreteConfig(**small))["conditions"]["zipf_energy"]
    staged = D.run_experiment(D.DiscreteConfig(**small, intent_curriculum="frequency"))
    staged = staged["conditions"]["zipf_energy"]
    assert staged["sp_mean"] > 0.95
    assert staged["seeds_with_one_protocol"] == 2 and plain["seeds_with_one_protocol"] == 0
    assert staged["cp_mean"] > plain["cp_mean"] + 0.3, (staged["cp_mean"], plain["cp_mean"])
