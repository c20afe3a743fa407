"""mjcomm reproduce: experiment selection, scaling and the tables (hand-built results)."""

import json
from pathlib import Path

import pytest

from mjcomm.cli import reproduce as Rp
from mjcomm.core import config as C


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
    assert len(every) == 21 and discrete  # 3 curve-only + 12 observer + 6 beyond the paper
    assert Rp.select(["beyond"])[0] == list(Rp.BEYOND)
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


def test_an_override_that_merges_two_table_cells_is_refused_before_anything_runs(
    tmp_path, monkeypatch
):
    def trained(*args, **kwargs):
        raise AssertionError("the reproduction started")

    monkeypatch.setattr(Rp, "_reproduce", trained)
    out = tmp_path / "repro"
    with pytest.raises(
        Rp.ReproduceError,
        match=r"paper_n2_traj_nocurr and paper_n2_traj_curr.*"
        r"\(N=2, curriculum off, receivers read trajectory\)",
    ):
        Rp.reproduce(out, overrides=["curriculum_iterations=0"], progress=False)
    assert not out.exists()
    with pytest.raises(
        Rp.ReproduceError, match="n_intents=5 gives paper_n2_traj_nocurr and paper_n5"
    ):
        Rp.experiment_configs(Rp.select(["n2", "n5"])[0], 1.0, ["n_intents=5"])
    # overrides that keep the cells apart, and selections without the tables, pass
    assert len(Rp.experiment_configs(Rp.OBSERVER, 1.0, ["iterations=100"])) == 12
    curves = Rp.experiment_configs(Rp.select(["curves", "beyond"])[0], 1.0, ["n_intents=5"])
    assert {c.n_intents for c in curves.values()} == {5}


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
    from mjcomm.evaluation import paper

    cfg = C.load_config(C.bundled_config_path("paper_n5_energy_curr")).to_dict()
    assert paper.paper_experiment(cfg) == "paper_n5_energy_curr"
    assert paper.paper_cell(cfg, "trajectory") == 0.44
    assert paper.paper_cell(dict(cfg, seed=3, eval_batch_size=64), "energy") == 0.70
    assert paper.paper_cell(dict(cfg, batch_size=128), "energy") is None  # not paper scale
    quick = C.load_config(C.bundled_config_path("quick")).to_dict()
    assert paper.paper_experiment(quick) is None


def test_the_keys_that_do_not_change_an_experiment_are_one_list():
    """A paper run computed another way (linalg, remat, devices) or recorded before those keys
    existed is still that paper experiment, in the report as in reproduce's run matching."""
    from mjcomm.evaluation import paper
    from mjcomm.training import grid as Gr

    cfg = C.load_config(C.bundled_config_path("paper_n2_traj_nocurr"))
    other_way = cfg.replace(linalg="xla", remat=False, devices=2, checkpoint_every=100)
    assert paper.paper_experiment(other_way.to_dict()) == "paper_n2_traj_nocurr"
    assert paper.paper_cell(other_way.to_dict(), "energy") == 0.97
    old_record = {k: v for k, v in cfg.to_dict().items() if k not in ("linalg", "remat")}
    assert paper.paper_experiment(old_record) == "paper_n2_traj_nocurr"
    assert Rp.config_differences(other_way, cfg) == []
    assert Rp.config_differences(cfg.replace(sigma_action=0.1), cfg) == ["sigma_action"]
    # a grid shares one program: its runs may not differ in how it is computed
    with pytest.raises(Gr.GridError, match="linalg"):
        Gr.check_grid({"a": cfg, "b": cfg.replace(linalg="xla")})
    Gr.check_grid({"a": cfg, "b": cfg.replace(seed=1, checkpoint_every=100, n_intents=5)})


def test_a_reproduction_in_a_process_other_than_the_primary_writes_nothing(tmp_path, monkeypatch):
    """Every process of a multi-process reproduction trains and evaluates the grids; only
    process 0 writes (here this process is told it is not): no log, table or discrete result,
    and a --force start over leaves what is there alone."""
    from mjcomm.core import sharding as S

    monkeypatch.setattr(S, "is_primary", lambda: False)
    Rp.reproduce(tmp_path / "new", only=["discrete"], command="c", progress=False, log=print)
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "reproduce.json").write_text("{}")
    Rp.reproduce(tmp_path / "old", only=["discrete"], force=True, progress=False, log=print)
    assert [p.name for p in (tmp_path / "old").iterdir()] == ["reproduce.json"]


def test_force_deletes_only_a_reproductions_folder(tmp_path):
    """--force starts a reproduction over, deleting its folder; a folder that holds no
    reproduction (a mistyped --out .) is refused with the fix, and nothing in it is touched."""
    from mjcomm.training.run import RunDirError

    (tmp_path / "work").mkdir()
    (tmp_path / "work" / "thesis.tex").write_text("x")
    with pytest.raises(RunDirError, match="no reproduction .*choose a new --out"):
        Rp.reproduce(tmp_path / "work", only=["discrete"], force=True, progress=False, log=print)
    assert [p.name for p in (tmp_path / "work").iterdir()] == ["thesis.tex"]
    assert not Rp.is_reproduction(tmp_path / "work")
    (tmp_path / "work" / Rp.LOG_NAME).write_text("")
    assert Rp.is_reproduction(tmp_path / "work")


def test_invocation_log_counts_a_cut_off_invocation_to_its_last_line(tmp_path):
    first = Rp.InvocationLog(tmp_path, "mjcomm reproduce --out x", ["GPU A"], "abc")
    first.write("  iteration 100/2500, 199 s")
    first.close()  # killed: no "done"
    with (tmp_path / Rp.LOG_NAME).open("a") as f:
        f.write('{"invocation": 0, "t_s": 9')  # a write torn by the kill
    second = Rp.InvocationLog(tmp_path, "mjcomm reproduce --out x --resume", ["GPU B"], "def")
    second.write("stopped: grid training stopped after iteration 150/2500 on request; ...")
    second.close()
    third = Rp.InvocationLog(tmp_path, "mjcomm reproduce --out x --resume", ["GPU B"], "def")
    third.write("done")
    third.close()
    runs = Rp.read_invocations(tmp_path / Rp.LOG_NAME)
    assert [r["stopped"] for r in runs] == [False, True, False]
    runs.pop(1)
    assert [r["command"] for r in runs] == [
        "mjcomm reproduce --out x",
        "mjcomm reproduce --out x --resume",
    ]
    assert [r["completed"] for r in runs] == [False, True]
    assert [(r["devices"], r["commit"]) for r in runs] == [(["GPU A"], "abc"), (["GPU B"], "def")]
    assert Rp.describe_per_invocation(Rp.per_invocation({"invocations": runs}, "devices")) == (
        "GPU A (invocation 1), GPU B (invocation 2)"
    )
    assert all(0 <= r["wall_s"] < 60 for r in runs)
    assert Rp.read_invocations(tmp_path / "missing.jsonl") == []


def test_devices_and_commits_named_per_invocation():
    """A reproduction resumed on another card names both; a log written before devices were
    recorded says so instead of naming the last invocation's card for all of them."""
    assert Rp.describe_per_invocation(["a", "a"]) == "a"
    assert Rp.describe_per_invocation(["a", None, "a", "b"]) == (
        "a (invocations 1, 3), not recorded (invocation 2), b (invocation 4)"
    )
    n2n5 = json.loads((COMMITTED_N10.parent / "reproduce_h200_n2n5" / "reproduce.json").read_text())
    assert Rp.describe_per_invocation(Rp.per_invocation(n2n5, "devices")) == (
        "not recorded (invocations 1-3), NVIDIA H100 80GB HBM3 (invocation 4)"
    )
    assert Rp.per_invocation({"provenance": {"commit": "abc"}}, "commit") == ["abc"]


def test_markdown_wall_time_of_several_invocations():
    result = {
        "wall_s": 314.0,
        "total_wall_s": 872.0,
        "invocations": [
            {"command": "a", "wall_s": 558.0, "completed": False},
            {"command": "a --resume", "wall_s": 314.0, "completed": True},
        ],
    }
    assert Rp._wall_line(result) == (
        "Wall time: 872 s over 2 invocations (558 s (cut off), 314 s), compiles included; an "
        "invocation that was cut off counts up to its last logged line, and work after its "
        "last checkpoint was done again"
    )
    result["invocations"][0]["stopped"] = True  # SIGTERM: a checkpoint at the chunk's end
    assert Rp._wall_line(result) == (
        "Wall time: 872 s over 2 invocations (558 s (stopped), 314 s), compiles included; one "
        "that stopped on a signal checkpointed the end of its last chunk, so none of its "
        "training was done again"
    )
    one = {"wall_s": 12.4, "invocations": [{"command": "a", "wall_s": 12.4, "completed": True}]}
    assert Rp._wall_line(one) == "Wall time: 12 s, compiles included"


def test_resumed_reproduction_reports_every_invocation(tmp_path):
    """The discrete tasks alone (seconds): run, then --resume; the second invocation reuses the
    results and the record counts both invocations."""
    out = tmp_path / "repro"
    lines = []
    first = Rp.reproduce(out, only=["discrete"], command="c1", progress=False, log=lines.append)
    assert [r["command"] for r in first["invocations"]] == ["c1"]
    assert first["total_wall_s"] == pytest.approx(first["invocations"][0]["wall_s"])
    assert [x.split("  ")[0] for x in lines] == ["discrete task 1", "discrete task 2"]
    with pytest.raises(Rp.R.RunDirError, match="--resume"):
        Rp.reproduce(out, only=["discrete"], command="c2", progress=False, log=lines.append)
    second = Rp.reproduce(
        out, only=["discrete"], resume=True, command="c2", progress=False, log=lines.append
    )
    assert [r["command"] for r in second["invocations"]] == ["c1", "c2"]
    assert all(r["completed"] for r in second["invocations"])
    assert second["discrete"] == first["discrete"]
    assert second["total_wall_s"] > second["wall_s"]
    text = (out / "tables.md").read_text()
    assert "over 2 invocations" in text
    saved = json.loads((out / "reproduce.json").read_text())
    assert saved["invocations"] == second["invocations"]
    # a stored discrete result of another config is refused on --resume, and kept
    stored = json.loads((out / "discrete_task2.json").read_text())
    stored["config"]["energy_weight"] = 123.0
    (out / "discrete_task2.json").write_text(json.dumps(stored))
    with pytest.raises(Rp.R.RunDirError, match="discrete task 2 of another config"):
        Rp.reproduce(out, only=["discrete"], resume=True, command="c3", progress=False)
    assert json.loads((out / "discrete_task2.json").read_text()) == stored


def test_resume_evaluates_trained_runs_without_training_them(tmp_path, monkeypatch):
    """A part whose training finished but whose evaluation was cut off (summary.json, no
    eval.json) is only evaluated on --resume; a run without summary.json is trained."""
    from mjcomm.training import grid as Gr

    base = C.load_config(Path(__file__).parent / "tiny.toml")
    configs = {
        "trained": base,
        "evaluated": base.replace(seed=1),
        "untrained": base.replace(seed=2),
    }
    out = tmp_path / "repro"
    for name, cfg in configs.items():
        run = out / "runs" / name
        run.mkdir(parents=True)
        Rp.R.write_record(run, cfg.replace(remat=False))  # remat: bookkeeping, same experiment
        if name != "untrained":
            (run / "summary.json").write_text("{}")
        if name == "evaluated":
            (run / "eval.json").write_text("{}")
    calls = []

    class Trained:  # what train_grid returns, as far as _run_grid reads it
        timing: dict = {}

        def __init__(self, names):
            self.names = names

    def train_grid(todo, *args, **kwargs):
        calls.append(("train", list(todo)))
        return Trained(list(todo))

    def evaluate_grid(pending, *args):
        calls.append(("eval", list(pending)))

    monkeypatch.setattr(Gr, "train_grid", train_grid)
    monkeypatch.setattr(Gr, "evaluate_grid", evaluate_grid)
    Rp._run_grid({k: configs[k] for k in ("trained", "evaluated")}, out, False, lambda _: None)
    assert calls == [("eval", ["trained"])]  # nothing trained again
    calls.clear()
    Rp._run_grid(configs, out, False, lambda _: None)
    assert calls == [("train", ["untrained"]), ("eval", ["trained", "untrained"])]
    with pytest.raises(Rp.R.RunDirError, match="another config"):
        Rp._run_grid({"trained": base.replace(batch_size=32)}, out, False, lambda _: None)


COMMITTED_N10 = Path(__file__).resolve().parents[1] / "eval" / "results" / "reproduce_h100_n10"


def test_runs_from_puts_a_reproduction_together_from_its_parts(tmp_path):
    """The committed H100 N = 10 runs, taken in without training: the tables are theirs."""
    out = tmp_path / "whole"
    lines = []
    result = Rp.reproduce(
        out,
        only=["n10"],
        runs_from=[COMMITTED_N10],
        command="c",
        progress=False,
        log=lines.append,
    )
    theirs = json.loads((COMMITTED_N10 / "reproduce.json").read_text())

    def cells(tables):
        return {
            (t["n_intents"], t["curriculum"], train, obs): (c[0], c[1])
            for t in tables
            for train, row in t["cells"].items()
            for obs, c in row.items()
        }

    ours = cells(result["observer_tables"])
    assert not any((out / "runs").iterdir())  # recorded in imported.json, not copied
    assert len(ours) == 8 and ours == cells(theirs["observer_tables"])
    assert result["curves"] == theirs["curves"]
    entry = result["imported"][str(COMMITTED_N10)]
    assert sorted(entry["runs"]) == sorted(Rp.GROUPS["n10"])
    assert entry["wall_s"] == theirs["wall_s"] and not entry["wall_of_every_invocation"]
    assert sum("taken from" in x for x in lines) == 4
    text = (out / "tables.md").read_text()
    assert "taken from `" in text and "(its last invocation only)" in text
    total = result["total_wall_s"] + theirs["wall_s"]
    assert f"All parts together: at least {total:.0f} s wall" in text
    # a later invocation keeps the record of what was taken
    again = Rp.reproduce(out, only=["n10"], resume=True, command="c2", progress=False, log=print)
    assert again["imported"] == result["imported"]


def test_runs_from_links_the_figure_of_the_same_runs_instead_of_drawing_it_again(tmp_path):
    """The committed curves part took one of its runs from the N = 10 part: a reproduction
    that takes the four runs from both parts has the very same runs, so it links that part's
    figure (one copy of each result) and copies nothing."""
    parts = [COMMITTED_N10, COMMITTED_N10.parent / "reproduce_h100_curves"]
    out = tmp_path / "curves"
    result = Rp.reproduce(out, only=["curves"], runs_from=parts, progress=False, log=print)
    (figure,) = result["figures"]
    assert (out / figure).resolve() == (parts[1] / "learning_curves.png").resolve()
    assert not (out / "learning_curves.png").exists() and not any((out / "runs").iterdir())
    assert f"[learning_curves.png]({figure})" in (out / "tables.md").read_text()
    assert [c["cp_mean"] for c in result["curves"]] == [
        json.loads((d / "eval.json").read_text())["cp_mean"]
        for d in Rp.run_dirs(out, [n for n in Rp.GROUPS["curves"]]).values()
    ]


def _fake_source(root: Path, name: str, **overrides) -> Path:
    from mjcomm.core import checkpoint as ckpt
    from mjcomm.training import run as R

    cfg = C.load_config(C.bundled_config_path(name)).replace(**overrides)
    run = root / "runs" / name
    run.mkdir(parents=True)
    R.write_record(run, cfg)
    ckpt.atomic_write_json(run / "summary.json", {})
    ckpt.atomic_write_json(run / "eval.json", {})
    ckpt.atomic_write_json(root / "reproduce.json", {"wall_s": 5.0, "total_wall_s": 7.0})
    return root


def test_runs_from_refuses_other_experiments_and_unfinished_targets(tmp_path):
    name = "paper_n2_traj_nocurr"
    configs = Rp.experiment_configs([name], 1.0, [])
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    with pytest.raises(Rp.ReproduceError, match="not the output of mjcomm reproduce"):
        Rp.plan_imports(out, configs, [tmp_path / "nothing"])
    other = _fake_source(tmp_path / "other", name, batch_size=64, checkpoint_every=100)
    with pytest.raises(Rp.ReproduceError, match=r"differs in batch_size\)"):
        Rp.plan_imports(out, configs, [other])
    with pytest.raises(Rp.ReproduceError, match="another experiment"):
        Rp.reproduce(tmp_path / "fresh", only=[name], runs_from=[other], progress=False)
    assert not (tmp_path / "fresh").exists()  # refused before anything was written
    same = _fake_source(tmp_path / "same", name, checkpoint_every=100)  # bookkeeping only
    (out / "runs" / name).mkdir()
    with pytest.raises(Rp.ReproduceError, match="holds an unfinished run"):
        Rp.plan_imports(out, configs, [same])
    assert Rp.plan_imports(out, configs, [same], fresh=True) == [(name, same)]
    (out / "runs" / name).rmdir()
    imported = Rp.import_runs(out, Rp.plan_imports(out, configs, [same]), log=print)
    assert imported[str(same)]["runs"] == [name]
    assert imported[str(same)]["wall_s"] == 7.0 and imported[str(same)]["wall_of_every_invocation"]
    assert not (out / "runs" / name).exists()  # recorded, not copied
    assert Rp.run_dirs(out, [name])[name].resolve() == (same / "runs" / name).resolve()
    assert imported[str(same)]["path_from_out"] == "../same"
    assert Rp.plan_imports(out, configs, [same]) == []  # taken: nothing more to take


def test_a_record_of_an_earlier_version_still_matches_its_hash():
    """The committed N = 2 runs were recorded before `linalg` existed: hashed as recorded, the
    config still matches, and only a changed value of the new field would not."""
    from mjcomm.core import checkpoint as ckpt

    run = COMMITTED_N10.parent / "reproduce_h200_n2n5" / "runs" / "paper_n2_traj_curr"
    stored = json.loads((run / "config.json").read_text())
    assert "linalg" not in stored["config"]
    cfg = Rp.R.read_config(run)
    assert ckpt.config_hash(cfg.to_dict()) != stored["config_hash"]  # the new key alone
    assert (
        ckpt.config_hash(C.as_recorded(cfg.to_dict(), stored["config"])) == (stored["config_hash"])
    )
    changed = cfg.replace(linalg="unrolled").to_dict()
    assert ckpt.config_hash(C.as_recorded(changed, stored["config"])) != stored["config_hash"]


def test_a_record_without_action_noise_ran_the_command_noise_whatever_the_default():
    """`action_noise` was added with 'command' and its default became 'disturbance': a record
    that lacks the key reads as 'command', hashes as recorded, and is still the paper's run."""
    from mjcomm.core import checkpoint as ckpt
    from mjcomm.evaluation import paper

    assert C.Config().action_noise == "disturbance"
    run = COMMITTED_N10.parent / "reproduce_h200_n2n5" / "runs" / "paper_n2_traj_curr"
    stored = json.loads((run / "config.json").read_text())
    assert "action_noise" not in stored["config"]
    cfg = Rp.R.read_config(run)
    assert cfg.action_noise == "command"
    assert ckpt.config_hash(C.as_recorded(cfg.to_dict(), stored["config"])) == stored["config_hash"]
    pushed = cfg.replace(action_noise="disturbance").to_dict()
    assert ckpt.config_hash(C.as_recorded(pushed, stored["config"])) != stored["config_hash"]
    assert paper.paper_experiment(stored["config"]) == "paper_n2_traj_curr"
    assert paper.paper_experiment(pushed) is None
    assert C.load_config(C.bundled_config_path("paper_n2_traj_curr")).action_noise == "command"


@pytest.fixture
def checkpoint_lookup(monkeypatch):
    """Stops training where it looks up its checkpoint; records the config hash it asks for."""
    seen = {}

    def stop(path, like, chash, mismatch):
        seen["chash"], seen["mismatch"] = chash, mismatch
        raise RuntimeError("stopped before training")

    monkeypatch.setattr(Rp.R, "load_matching_checkpoint", stop)  # grid.py calls it too
    return seen


def test_resume_takes_a_record_without_the_fields_added_since(tmp_path, checkpoint_lookup):
    """`mjcomm train --resume` of a run recorded before a field existed gets past the record's
    hash check and looks for its checkpoint under that hash (stopped there: no training)."""
    from mjcomm.core import checkpoint as ckpt

    out = tmp_path / "run"
    out.mkdir()
    Rp.R.write_record(out, C.load_config(Path(__file__).parent / "tiny.toml"))
    record = json.loads((out / "config.json").read_text())
    del record["config"]["linalg"]
    record["config_hash"] = ckpt.config_hash(record["config"])
    (out / "config.json").write_text(json.dumps(record))
    with pytest.raises(RuntimeError, match="stopped before training"):
        Rp.R.train_run(None, out, resume=True, progress=False)
    assert checkpoint_lookup["chash"] == record["config_hash"]


def test_grid_resume_takes_a_grid_json_without_the_fields_added_since(tmp_path, checkpoint_lookup):
    """The same for a grid checkpoint: an earlier grid.json's configs lack the new field."""
    from mjcomm.core import checkpoint as ckpt
    from mjcomm.training import grid as Gr

    cfg = C.load_config(Path(__file__).parent / "tiny.toml")
    configs = {"a": cfg, "b": cfg.replace(seed=1)}
    grid_dir = tmp_path / "grid"
    grid_dir.mkdir()
    earlier = {
        n: {k: v for k, v in c.to_dict().items() if k != "linalg"} for n, c in configs.items()
    }
    (grid_dir / "grid.json").write_text(json.dumps({"runs": list(configs), "configs": earlier}))
    with pytest.raises(RuntimeError, match="stopped before training"):
        Gr.train_grid(configs, {n: tmp_path / n for n in configs}, grid_dir, progress=False)
    assert checkpoint_lookup["chash"] == ckpt.config_hash(earlier)


def test_grid_checkpoint_of_another_grid_names_what_differs(tmp_path, checkpoint_lookup):
    """The error for a grid.json of other configs names the runs and fields that differ."""
    from mjcomm.training import grid as Gr

    cfg = C.load_config(Path(__file__).parent / "tiny.toml")
    configs = {"a": cfg, "b": cfg.replace(seed=1)}
    grid_dir = tmp_path / "grid"
    grid_dir.mkdir()
    earlier = {"a": cfg.replace(linalg="fused_batch_last").to_dict(), "c": cfg.to_dict()}
    (grid_dir / "grid.json").write_text(json.dumps({"runs": ["a", "c"], "configs": earlier}))
    with pytest.raises(RuntimeError, match="stopped before training"):
        Gr.train_grid(configs, {n: tmp_path / n for n in configs}, grid_dir, progress=False)
    message = checkpoint_lookup["mismatch"]
    assert "run 'c' only there" in message and "run 'b' only here" in message
    assert "run 'a': linalg='fused_batch_last' there, 'xla' here" in message
    assert message.endswith(": use a new --out or --force")
    assert Gr.grid_differences({}, {"a": cfg.to_dict()}) == ""
    assert Gr.grid_differences({"a": cfg.to_dict()}, {"a": cfg.to_dict()}) == ""


def test_the_beyond_table_sets_each_frequency_run_beside_its_paper_method_run(tmp_path):
    """Hand-built eval.json files: the table carries each run's figures, those of the
    paper-method run it is compared with, and the paper's observer figures for that cell."""
    from mjcomm.core import checkpoint as ckpt

    def ev(sp, cp, energy_obs):
        return {
            "sp_mean": sp,
            "cp_mean": cp,
            "cp_sem": 0.01,
            "majority_baseline": 0.438,
            "observer": {
                "trajectory": {"final_mean": 0.3},
                "energy": {"final_mean": energy_obs},
            },
            "energy": {"spearman_mean": -0.3},
        }

    out = tmp_path / "out"
    for name, e in {
        "beyond_n5_energy": ev(1.0, 0.92, 0.96),
        "paper_n5_energy_nocurr": ev(0.68, 0.56, 0.62),
    }.items():
        run = _fake_source(out, name)
        ckpt.atomic_write_json(run / "runs" / name / "eval.json", e)
    rows = Rp.beyond_table(out, ["paper_n5_energy_nocurr", "beyond_n5_energy"])
    assert len(rows) == 1
    row = rows[0]
    assert row["compared_with"] == "paper_n5_energy_nocurr"
    assert row["frequency_method"]["observer"]["energy"] == 0.96
    assert row["paper_method"]["cp_mean"] == 0.56
    assert row["paper_observer"] == {"trajectory": 0.44, "energy": 0.6}
    text = "\n".join(Rp._beyond_markdown(rows))
    assert (
        "| 5 | energy | frequency-ordered | 1.000 | 0.920 (0.010) | 0.300 | 0.960 | -0.30 |" in text
    )
    assert (
        "| 5 | energy | paper's (mjcomm) | 0.680 | 0.560 (0.010) | 0.300 | 0.620 | -0.30 |" in text
    )
    assert "| 5 | energy | the paper's figures | - | - | 0.44 | 0.6 | - |" in text
    alone = Rp.beyond_table(out, ["beyond_n5_energy"])  # its paper-method run not reproduced
    assert alone[0]["paper_method"] is None
