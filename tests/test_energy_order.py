"""The energy-order recipe (eval/energy_order.py) on hand-built metrics with known answers."""

import importlib.util
import json

import pytest

from .conftest import REPO

spec = importlib.util.spec_from_file_location("energy_order", REPO / "eval" / "energy_order.py")
energy_order = importlib.util.module_from_spec(spec)
spec.loader.exec_module(energy_order)


def test_rows_average_the_pairs_and_count_those_whose_intent_0_costs_more(tmp_path):
    lines = [
        {
            "iteration": 10,
            "energy_per_intent": [[50, 20], [19, 30], [60, 19]],
            "sp_accuracy": [1, 0.5, 0.75],
        },
        {
            "iteration": 20,
            "energy_per_intent": [[18, 20], [19, 30], [20, 21]],
            "sp_accuracy": [0, 0, 0.3],
        },
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    rows = energy_order.rows(tmp_path)
    assert [r["iteration"] for r in rows] == [10, 20]
    assert rows[0]["energy_per_intent"] == [43.0, 23.0]
    assert rows[0]["pairs_intent0_dearer"] == 2 and rows[1]["pairs_intent0_dearer"] == 0
    assert rows[0]["sp_accuracy"] == 0.75 and rows[1]["sp_accuracy"] == 0.1
    text = energy_order.table({"variants": {"zipf_cost": rows}})
    assert "| zipf_cost | 10 | 43.0, 23.0 | 2/3 | 0.750 |" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--iterations", "15"], "--iterations 15: use pairs >= 1"),
        (["--pairs", "0"], "--pairs 0 --batch 128 --iterations 100"),
    ],
)
def test_bad_arguments_exit_with_one_line_before_any_work(tmp_path, args, message):
    with pytest.raises(SystemExit) as e:
        energy_order.main(["--out", str(tmp_path / "new"), *args])
    assert message in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "new").exists()


def test_an_existing_out_is_refused(tmp_path):
    (tmp_path / "old").mkdir()
    with pytest.raises(SystemExit, match="exists: choose a new directory"):
        energy_order.main(["--out", str(tmp_path / "old")])
