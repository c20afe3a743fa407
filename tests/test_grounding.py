"""The grounding studies (eval/grounding.py): their grids and tables on hand-built rows."""

import importlib.util

import pytest

from mjcomm.core import config as C
from mjcomm.training import grid as Gr

from .conftest import REPO

spec = importlib.util.spec_from_file_location("grounding", REPO / "eval" / "grounding.py")
grounding = importlib.util.module_from_spec(spec)
spec.loader.exec_module(grounding)


def test_each_study_is_one_valid_grid_of_the_variants_it_names():
    sizes = {"noise": 8, "map": 24, "method": 24}
    for study, size in sizes.items():
        studied = grounding.variants(study)
        assert len(studied) == size, study
        configs = {n: C.from_dict({**grounding.SCALES["cpu"], **v}) for n, v in studied.items()}
        Gr.check_grid(configs)  # they differ only in condition keys
    lam = {v["energy_weight"] for v in grounding.variants("map").values()}
    assert max(lam) / min(lam) >= 100  # two decades
    method = grounding.variants("method", ("paper", "frequency_disturbance"), (5,))
    assert sorted(method) == [
        "frequency_disturbance_n5_energy",
        "frequency_disturbance_n5_trajectory",
        "paper_n5_energy",
        "paper_n5_trajectory",
    ]
    assert method["frequency_disturbance_n5_energy"]["intent_curriculum"] == "frequency"
    assert method["paper_n5_energy"]["action_noise"] == "command"
    rules = grounding.variants("rules", grounding.RULES_METHODS)
    assert len(rules) == 2 * 2 * 4  # methods x N x lambda
    lam = {v["energy_weight"] for v in rules.values()}
    assert max(lam) / min(lam) >= 1000  # three decades, in the price unit
    assert {v["energy_unit"] for v in rules.values()} == {"visible"}
    for view in ("positions_rotations", "positions"):  # the view is an experiment key
        scale = {**grounding.SCALES["cpu_learn"], "view": view}
        Gr.check_grid({n: C.from_dict({**scale, **v}) for n, v in rules.items()})
    # --lambdas picks the rules study's lambdas; a method's keys name it back from a row
    picked = grounding.variants("rules", ("newest_frequency_disturbance",), (5,), (0.1,))
    assert list(picked) == ["newest_frequency_disturbance_n5_lam0.1"]
    over = picked["newest_frequency_disturbance_n5_lam0.1"]
    assert over["curriculum_credit"] == "newest" and over["energy_weight"] == 0.1
    row = {**over, "action_noise": "disturbance"}
    assert grounding.method_of(row) == "newest_frequency_disturbance"
    assert grounding.method_of({**row, "curriculum_credit": "all"}) == "frequency_disturbance"
    # a --set on a method's own key: the exact method where there is one, else the closest
    mirrored = {**row, "curriculum_credit": "all", "other_play": "mirror"}
    assert grounding.method_of(mirrored) == "mirror_frequency_disturbance"
    paper = {**grounding.METHODS["paper"], "other_play": "mirror"}
    assert grounding.method_of(paper) == "paper + other_play=mirror"
    # the energy schedule is a condition: annealed and constant lambda train as one grid
    pair = ("mirror_frequency_disturbance", "annealed_mirror_frequency_disturbance")
    annealed = grounding.variants("rules", pair, (5, 10), (0.1,))
    sorted_gpu = {**grounding.SCALES["gpu"], "intent_assignment": "energy_sorted"}
    Gr.check_grid({n: C.from_dict({**sorted_gpu, **v}) for n, v in annealed.items()})
    row = annealed["annealed_mirror_frequency_disturbance_n10_lam0.1"]
    assert row["energy_anneal_from"] == grounding.ANNEAL_FROM < row["energy_weight"]
    assert grounding.method_of(row) == "annealed_mirror_frequency_disturbance"
    assert "energy_anneal_from" not in annealed["mirror_frequency_disturbance_n5_lam0.1"]
    # a sort held to its noise is a --set of the method's: named as what differs
    assert (
        grounding.method_of({**row, "assignment_min_z": 2.0})
        == "annealed_mirror_frequency_disturbance + assignment_min_z=2.0"
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--study", "map", "--lambdas", "0.1"], "--lambdas with --study map"),
        (["--study", "rules", "--lambdas", "-1"], "--lambdas [-1.0]: use numbers >= 0"),
    ],
)
def test_bad_lambdas_are_refused_in_one_line(tmp_path, args, message):
    with pytest.raises(SystemExit, match=message.replace("[", r"\[").replace("]", r"\]")):
        grounding.main([*args, "--out", str(tmp_path / "new")])


def _row(variant, seed, noise, curriculum, obs_energy, cp):
    return {
        "run": f"{variant}_s{seed}",
        "variant": variant,
        "seed": seed,
        "n_intents": 5,
        "receiver_input": "energy",
        "action_noise": noise,
        "intent_curriculum": curriculum,
        "majority": 0.438,
        "sp": 1.0,
        "cp": cp,
        "observer_energy": obs_energy,
        "observer_trajectory": 0.3,
        "spearman": -0.5,
    }


def test_seeds_aggregate_to_mean_and_sample_std_and_sit_beside_the_paper():
    rows = [
        _row("paper_n5_energy", 0, "command", "none", 0.6, 0.5),
        _row("paper_n5_energy", 1, "command", "none", 0.7, 0.7),
        _row("frequency_disturbance_n5_energy", 0, "disturbance", "frequency", 0.9, 0.9),
        _row("frequency_disturbance_n5_energy", 1, "disturbance", "frequency", 1.0, 0.9),
    ]
    agg = {a["variant"]: a for a in grounding.aggregate(rows)}
    assert agg["paper_n5_energy"]["cp"] == pytest.approx(0.6)
    assert agg["paper_n5_energy"]["cp_std"] == pytest.approx(0.141, abs=1e-3)  # ddof 1
    assert agg["frequency_disturbance_n5_energy"]["seeds"] == 2
    text = grounding.beside_paper(rows)
    line = next(x for x in text.splitlines() if x.startswith("| 5 | energy | energy |"))
    # majority, the paper's figure (N = 5, energy receivers, energy observer), then the methods
    assert line == "| 5 | energy | energy | 0.438 | 0.600 | 0.650 ± 0.071 | 0.950 ± 0.071 |"


def test_a_method_names_an_experiment_key_only_away_from_its_config_default():
    """`_method` takes its defaults from `Config`: a key left at its default (the assignment,
    the credit) stays out of the method, so one grid holds methods that leave it alone, and
    the weighting and other-play are always named."""
    default = C.Config()
    same = grounding._method(
        "disturbance",
        "frequency",
        intent_assignment=default.intent_assignment,
        curriculum_credit=default.curriculum_credit,
    )
    assert (
        same
        == grounding.METHODS["frequency_disturbance"]
        == {
            "action_noise": "disturbance",
            "intent_curriculum": "frequency",
            "intent_weighting": default.intent_weighting,
            "other_play": default.other_play,
        }
    )
    assert grounding.METHODS["energy_sorted_frequency_disturbance"] == dict(
        same, intent_assignment="energy_sorted"
    )
    assert grounding.METHODS["newest_frequency_disturbance"]["curriculum_credit"] == "newest"
    assert "intent_assignment" not in grounding.METHODS["mirror_frequency_disturbance"]
