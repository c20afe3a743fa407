"""The 2 x 2 table recipe on hand-built run directories with known answers."""

import importlib.util
import json

from .conftest import REPO

spec = importlib.util.spec_from_file_location("paper_tables", REPO / "eval" / "paper_tables.py")
paper_tables = importlib.util.module_from_spec(spec)
spec.loader.exec_module(paper_tables)


def fake_run(path, n, curriculum, receiver_input, tau, phi):
    path.mkdir()
    cfg = {"n_intents": n, "curriculum_iterations": curriculum, "receiver_input": receiver_input}
    (path / "config.json").write_text(json.dumps({"config": cfg}))
    obs = {
        "trajectory": {"final_mean": tau, "final_std": 0.01},
        "energy": {"final_mean": phi, "final_std": 0.02},
    }
    (path / "eval.json").write_text(json.dumps({"majority_baseline": 0.438, "observer": obs}))
    return path


def test_tables_place_each_run_in_its_cell(tmp_path):
    runs = [
        fake_run(tmp_path / "a", 5, 0, "trajectory", 0.40, 0.70),
        fake_run(tmp_path / "b", 5, 0, "energy", 0.45, 0.65),
        fake_run(tmp_path / "c", 5, 500, "trajectory", 0.50, 0.80),
    ]
    tables = paper_tables.collect(runs)
    assert set(tables) == {(5, False), (5, True)}
    cells = tables[(5, False)]["cells"]
    assert cells["trajectory"]["energy"][0] == 0.70 and cells["energy"]["trajectory"][0] == 0.45
    text = paper_tables.format_tables(tables)
    assert "0.700 ± 0.020 [paper 0.76]" in text and "0.450 ± 0.010 [paper 0.44]" in text
    assert "(no run)" in text  # N=5 with curriculum has no energy-trained run
