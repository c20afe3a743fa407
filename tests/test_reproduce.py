"""mjcomm reproduce: experiment selection, scaling and the tables (hand-built results)."""

import pytest

from mjcomm import config as C
from mjcomm import reproduce as Rp


def test_select_groups_and_names():
    names, discrete = Rp.select(["n2", "discrete", "paper_n10_zipf"])
    assert names == [
        "paper_n2_traj_nocurr",
        "paper_n2_traj_curr",
        "paper_n2_energy_nocurr",
        "paper_n2_energy_curr",
        "paper_n10_zipf",
    ]
    assert discrete
    every, discrete = Rp.select(None)
    assert len(every) == 15 and discrete  # 3 curve-only configs + 12 observer configs
    with pytest.raises(Rp.ReproduceError, match="--only 'n3'"):
        Rp.select(["n3"])


def test_scale_shrinks_only_sizes_and_iterations():
    paper = C.load_config(C.bundled_config_path("paper_n5_traj_curr"))
    assert Rp.scaled(paper, 1.0) == paper
    small = Rp.scaled(paper, 0.1)
    assert small.batch_size == 102 and small.iterations == 200
    assert small.curriculum_iterations == 50 and small.log_every == 5
    assert small.iterations % small.log_every == 0 and small.checkpoint_every == 50
    assert small.observer_iterations == 50  # the paper's 500 for N <= 5, scaled
    same = ("population_size", "horizon", "substeps", "sigma_pos", "energy_weight", "n_intents")
    for key in same:
        assert getattr(small, key) == getattr(paper, key)
    with pytest.raises(Rp.ReproduceError, match="--scale 0"):
        Rp.scaled(paper, 0)


def test_markdown_puts_every_cell_beside_the_paper():
    result = {
        "command": "mjcomm reproduce --out x",
        "scale": 1.0,
        "provenance": {"devices": ["cpu"], "commit": "abc"},
        "wall_s": 12.0,
        "timings": {
            "grid1": {
                "runs": ["a", "b"],
                "train_s": 9.0,
                "grid": {"iterations_per_s": 2.5, "first_chunk_s": 4.0},
                "eval_s": 2.0,
            },
            "discrete_task1": {"s": 1.0},
        },
        "curves": [
            {
                "condition": "Zipf",
                "config": "paper_n10_zipf",
                "sp_mean": 0.9,
                "cp_mean": 0.2,
                "cp_std": 0.1,
                "majority_baseline": 0.34,
            }
        ],
        "observer_tables": [
            {
                "n_intents": 2,
                "curriculum": False,
                "majority_baseline": 0.667,
                "cells": {"energy": {"energy": [0.99, 0.01, "r"]}},
                "paper": {"energy": {"energy": 0.997}, "trajectory": {"trajectory": 0.75}},
            }
        ],
        "discrete": [
            {"task": 1, "conditions": {"zipf": {"ours": "0.2 ± 0.1", "paper": "0.15 ± 0.12"}}}
        ],
    }
    text = Rp.format_markdown(result)
    assert "| energy | (not run) (paper: -) | 0.990 ± 0.010 (paper: 0.997) |" in text
    assert "| trajectory | (not run) (paper: 0.75) | (not run) (paper: -) |" in text
    assert "| Zipf | 0.900 | 0.200 ± 0.100 | 0.340 |" in text
    assert "| zipf | 0.2 ± 0.1 | 0.15 ± 0.12 |" in text
    assert (
        "- grid1: 2 runs, train 9 s, 2.50 iterations/s after a first chunk of 4 s (compiles "
        "included), evaluation 2 s" in text
    )


def test_paper_figures_only_for_paper_experiments():
    from mjcomm import paper

    cfg = C.load_config(C.bundled_config_path("paper_n5_energy_curr")).to_dict()
    assert paper.paper_experiment(cfg) == "paper_n5_energy_curr"
    assert paper.paper_cell(cfg, "trajectory") == 0.44
    assert paper.paper_cell(dict(cfg, seed=3, eval_batch_size=64), "energy") == 0.70
    assert paper.paper_cell(dict(cfg, batch_size=128), "energy") is None  # not paper scale
    quick = C.load_config(C.bundled_config_path("quick")).to_dict()
    assert paper.paper_experiment(quick) is None
