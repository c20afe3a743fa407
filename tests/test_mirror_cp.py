"""eval/mirror_cp.py: cross-play up to the arm's mirror images, on hand-built matrices."""

import importlib.util

import numpy as np

from .conftest import REPO

spec = importlib.util.spec_from_file_location("mirror_cp", REPO / "eval" / "mirror_cp.py")
mirror_cp = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mirror_cp)


def test_arm4s_mirror_images_compose_as_the_alignment_assumes(arm):
    mirror_cp._check_group(arm.mirror_signs())  # row g * row h == row g XOR h


def test_a_pair_on_the_mirror_code_is_aligned_by_its_reflection():
    """Pairs 0 and 1 share a code; pair 2 holds its mirror image under x -> -x (and y -> -y):
    each pair reads itself and its kind perfectly and the other kind never. Its code is
    invariant under the half turn, as arm4's trained codes are."""
    same = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    flipped = 1.0 - same  # a reflected sender is read by the other kind only
    matrices = np.stack([same, flipped, flipped, same])  # identity, x, y, half turn
    s = mirror_cp.summary(matrices)
    assert s["cp"] == round(2 / 6, 3)
    assert s["cp_aligned"] == 1.0
    assert s["images"][0] == "identity"
    assert s["images"][2] in ("x -> -x", "y -> -y")
    # pairs 1 and 2 both reflected: pair 2 joins pair 0's code and pair 1 leaves it
    both = mirror_cp.aligned(matrices, np.array([0, 1, 1]))
    np.testing.assert_array_equal(both, [[1, 0, 1], [0, 1, 0], [1, 0, 1]])


def test_a_run_from_a_held_start_pose_is_refused(arm, monkeypatch, tmp_path):
    """Mirror images are symmetries only from rest: a run of start_pose='raised' is refused
    with the reason, before anything is rolled out."""
    import pytest

    from mjcomm.core.config import Config
    from mjcomm.game import rules as G

    game = G.make_game(arm, Config(start_pose="raised"))
    monkeypatch.setattr(mirror_cp.R, "load_population", lambda d: (game, None))
    with pytest.raises(ValueError, match="start_pose='raised', which has no mirror image"):
        mirror_cp.mirror_matrices(tmp_path, 8)
