"""Reliability: exact resume after SIGKILL, determinism, the NaN guard and one-line errors."""

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm import cli
from mjcomm.core import checkpoint as ckpt
from mjcomm.training import population as Pop
from mjcomm.training import run as R

from .conftest import TINY, mjcomm_cli


def _arrays(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _assert_same_run(a, b):
    assert (a / "metrics.jsonl").read_text() == (b / "metrics.jsonl").read_text()
    pa, pb = _arrays(a / "population.npz"), _arrays(b / "population.npz")
    assert pa.keys() == pb.keys()
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    ca = _arrays(a / json.loads((a / "checkpoint.json").read_text())["file"])
    cb = _arrays(b / json.loads((b / "checkpoint.json").read_text())["file"])
    for k in ca:  # optimiser states and PRNG keys too
        np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    assert sa["accuracy_matrix"] == sb["accuracy_matrix"]


def test_sigkill_then_resume_equals_uninterrupted_run(tiny_setup, tiny_run, tmp_path):
    """SIGKILL the training process at a random point after a random number of logged chunks,
    resume it, and get bit-for-bit the run that was never interrupted. (The resume runs in this
    process, on the compiled trainer; `mjcomm train --resume` in a process of its own is
    tested below, from a checkpoint of an earlier version.)

    The kill point comes from a seed that is printed (shown with a failure) and named in every
    assertion: ``MJCOMM_KILL_SEED=SEED python -m pytest -k sigkill`` replays it."""
    seed = int(os.environ.get("MJCOMM_KILL_SEED") or random.SystemRandom().randrange(2**32))
    print(f"kill point seed: MJCOMM_KILL_SEED={seed}")
    rng = random.Random(seed)
    lines_before_kill = rng.randint(1, 4)  # of 6 chunks; checkpoints every chunk
    delay = rng.uniform(0.0, 0.3)
    replay = f"replay with MJCOMM_KILL_SEED={seed} ({lines_before_kill} lines, {delay:.3f} s)"
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mjcomm", "train", "--config", str(TINY), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    metrics = out / "metrics.jsonl"
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if metrics.is_file() and metrics.read_text().count("\n") >= lines_before_kill:
            break
        time.sleep(0.01)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "summary.json").exists(), "the run finished before it was killed; " + replay
    # killed between a metrics line and its checkpoint, there may be no checkpoint yet:
    # the resume then starts again from iteration 0 (and drops the orphaned lines)
    manifest = out / "checkpoint.json"
    kept = json.loads(manifest.read_text())["iteration"] if manifest.is_file() else 0
    R.train_run(None, out, resume=True, progress=False, trainer=tiny_setup[2])
    try:
        _assert_same_run(tiny_run, out)
    except AssertionError as e:
        raise AssertionError(f"{e}; {replay}") from None
    record = json.loads((out / "config.json").read_text())
    assert record["resumed"][0]["from_iteration"] == kept, replay
    # a complete run is not resumed again
    again = mjcomm_cli("train", "--resume", out, check=False)
    assert again.returncode == 2 and "the run is complete" in again.stderr


def test_sigterm_checkpoints_at_the_chunk_then_resume_equals_uninterrupted_run(
    tiny_setup, tiny_run, tmp_path
):
    """SIGTERM (what ``timeout`` sends) while training: the run stops at the end of that chunk
    with a checkpoint of it, though none was due (checkpoint_every=100 of 150), exits 143 with
    one line, and ``--resume`` from there gives bit-for-bit the uninterrupted run."""
    out = tmp_path / "stopped"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mjcomm", "train", "--config", str(TINY), "--out", str(out)]
        + ["--set", "checkpoint_every=100", "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    metrics = out / "metrics.jsonl"
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if metrics.is_file() and metrics.read_text().count("\n") >= 1:  # inside the loop
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    stderr = proc.communicate(timeout=600)[1]
    lines = stderr.strip().splitlines()
    assert proc.returncode == 143, stderr
    assert "SIGTERM: stopping after this chunk" in lines[0], stderr
    assert len(lines) == 2 and "Traceback" not in stderr, stderr
    assert lines[1].startswith("mjcomm: training stopped after iteration ") and lines[1].endswith(
        "continue it with --resume"
    ), stderr
    stopped_at = int(lines[1].split("iteration ")[1].split("/")[0])
    assert 25 <= stopped_at < 150 and stopped_at % 25 == 0, stderr
    assert json.loads((out / "checkpoint.json").read_text())["iteration"] == stopped_at
    assert len(R.read_metrics(out)) == stopped_at // 25  # nothing after the checkpoint
    assert not (out / "summary.json").exists()
    R.train_run(None, out, resume=True, progress=False, trainer=tiny_setup[2])  # compiled
    assert json.loads((out / "config.json").read_text())["resumed"][0]["from_iteration"] == (
        stopped_at
    )
    _assert_same_run(tiny_run, out)


def test_signal_stop_is_armed_only_while_training(tiny_setup):
    """`SignalStop` catches SIGINT only inside `Pop.train`: the state after the signalled
    chunk is checkpointed, `Stopped` names its iteration, and the handler is restored."""
    cfg, game, trainer = tiny_setup
    before = signal.getsignal(signal.SIGINT)
    stop, saved = Pop.SignalStop(), []

    def callback(iteration, metrics):
        if iteration == 2 * cfg.log_every:
            signal.raise_signal(signal.SIGINT)  # handled here: no KeyboardInterrupt

    with pytest.raises(Pop.Stopped) as stopped:
        Pop.train(
            game,
            Pop.pair_keys(cfg.seed, cfg.population_size),
            callback,
            trainer,
            checkpoint_fn=lambda it, st: saved.append(it),
            checkpoint_every=100,
            stop=stop,
        )
    assert stopped.value.iteration == 2 * cfg.log_every and saved == [2 * cfg.log_every]
    assert stop.signum == signal.SIGINT and signal.getsignal(signal.SIGINT) is before


def test_a_stop_asked_by_another_process_stops_this_one(tiny_setup, monkeypatch):
    """In a multi-process run every process stops after the same chunk: here this process's
    ``stop`` says no, but the (simulated) other process's says yes at the first chunk."""
    from jax.experimental import multihost_utils

    cfg, game, trainer = tiny_setup
    gathered = []

    def allgather(x, tiled=False):
        if tiled:  # `mjcomm.core.sharding.to_host`: this process holds every shard here
            return np.asarray(x)
        gathered.append(bool(x))
        return np.array([bool(x), True])  # the stop flags: this process, then the other one

    monkeypatch.setattr(jax, "process_count", lambda: 2)
    monkeypatch.setattr(multihost_utils, "process_allgather", allgather)
    with pytest.raises(Pop.Stopped) as stopped:
        Pop.train(
            game,
            Pop.pair_keys(cfg.seed, cfg.population_size),
            trainer=trainer,
            stop=lambda: False,
        )
    assert stopped.value.iteration == cfg.log_every and gathered == [False]


def test_same_seed_gives_identical_runs(tiny_setup, tiny_run, tmp_path):
    """A second run of one config and seed (here in the test process, the first was the CLI's
    own process) writes an identical metrics.jsonl, parameters, optimiser states and keys."""
    cfg, _, trainer = tiny_setup
    R.train_run(cfg, tmp_path / "again", progress=False, trainer=trainer)
    _assert_same_run(tiny_run, tmp_path / "again")


def test_a_process_other_than_the_primary_writes_nothing(tiny_setup, tmp_path, monkeypatch):
    """In a multi-process run every process trains, and only process 0 writes (here this
    process is told it is not process 0): no file, no directory, the same summary."""
    from mjcomm.core import sharding as S

    cfg, _, trainer = tiny_setup
    monkeypatch.setattr(S, "is_primary", lambda: False)
    summary = R.train_run(
        cfg.replace(iterations=50), tmp_path / "run", progress=False, trainer=trainer
    )
    assert list(tmp_path.iterdir()) == []
    assert len(summary["sp_accuracy"]) == cfg.population_size


def _unfinished_copy(tiny_run, dst):
    """A run killed after its last checkpoint: everything but population and summary."""
    dst.mkdir()
    for name in ("config.json", "metrics.jsonl", "checkpoint.json"):
        shutil.copy(tiny_run / name, dst / name)
    npz = json.loads((tiny_run / "checkpoint.json").read_text())["file"]
    shutil.copy(tiny_run / npz, dst / npz)
    return dst / npz


def test_corrupted_and_mismatched_checkpoints_are_refused(tiny_run, tmp_path):
    npz = _unfinished_copy(tiny_run, tmp_path / "corrupt")
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    proc = mjcomm_cli("train", "--resume", tmp_path / "corrupt", check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "corrupted (SHA-256 differs)" in lines[0] and "--force" in lines[0]
    assert not (tmp_path / "corrupt" / "population.npz").exists()

    _unfinished_copy(tiny_run, tmp_path / "other")
    manifest = json.loads((tmp_path / "other" / "checkpoint.json").read_text())
    manifest["config_hash"] = "0" * 16
    (tmp_path / "other" / "checkpoint.json").write_text(json.dumps(manifest))
    proc = mjcomm_cli("train", "--resume", tmp_path / "other", check=False)
    assert proc.returncode == 2 and "written by another config" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_checkpoint_from_before_a_condition_field_existed_resumes_to_the_same_run(
    tiny_run, tmp_path
):
    """A checkpoint written before the condition fields ``balanced_intents`` and ``other_play``
    existed (the same arrays without them) resumes, the fields taken from the config, and gives
    bit-for-bit the uninterrupted run."""
    import hashlib

    out = tmp_path / "older"
    npz = _unfinished_copy(tiny_run, out)
    with np.load(npz) as stored:
        arrays = {k: stored[k] for k in stored.files}
    dropped = [k for k in arrays if k.endswith(("balanced_intents", "other_play"))]
    assert len(dropped) == 2, sorted(arrays)
    for k in dropped:
        del arrays[k]
    with open(npz, "wb") as fh:
        np.savez(fh, **arrays)
    manifest = json.loads((out / "checkpoint.json").read_text())
    manifest["sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    (out / "checkpoint.json").write_text(json.dumps(manifest))
    mjcomm_cli("train", "--resume", out, "--quiet")
    assert (out / "metrics.jsonl").read_text() == (tiny_run / "metrics.jsonl").read_text()
    ours, theirs = _arrays(out / "population.npz"), _arrays(tiny_run / "population.npz")
    assert ours.keys() == theirs.keys()
    for k in ours:
        np.testing.assert_array_equal(ours[k], theirs[k], err_msg=k)
    summary = [json.loads((d / "summary.json").read_text()) for d in (out, tiny_run)]
    assert summary[0]["accuracy_matrix"] == summary[1]["accuracy_matrix"]


def _poisoned(trainer, at_call, pair):
    """A trainer whose step puts NaN into one pair's receiver before its ``at_call``-th chunk
    (1-based): the first iteration of that chunk has a non-finite loss."""
    calls = {"n": 0}
    step = trainer.step

    def poisoned_step(state):
        calls["n"] += 1
        if calls["n"] == at_call:
            recv = jax.tree_util.tree_map(lambda x: x.at[pair].set(jnp.nan), state.params.receiver)
            state = state._replace(params=state.params._replace(receiver=recv))
        return step(state)

    return trainer._replace(step=poisoned_step)


def test_nan_guard_names_iteration_and_pair(tiny_setup):
    cfg, game, trainer = tiny_setup
    seen = []
    with pytest.raises(Pop.NonFiniteError) as info:
        Pop.train(
            game,
            Pop.pair_keys(cfg.seed, cfg.population_size),
            lambda it, m: seen.append(it),
            _poisoned(trainer, at_call=3, pair=1),
            checkpoint_fn=lambda it, st: seen.append(("ckpt", it)),
            checkpoint_every=25,
        )
    assert info.value.iteration == 51 and info.value.pairs == [1]
    assert info.value.phase == "protocol"
    assert seen == [25, ("ckpt", 25), 50, ("ckpt", 50)]  # nothing of the bad chunk


def test_nan_stops_the_cli_and_keeps_the_last_good_checkpoint(
    tiny_setup, tmp_path, monkeypatch, capsys
):
    _, game, trainer = tiny_setup
    monkeypatch.setattr(Pop, "make_trainer", lambda g: _poisoned(trainer, 4, 2))
    out = tmp_path / "nan"
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "--config", str(TINY), "--out", str(out), "--quiet"])
    assert info.value.code == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mjcomm: error: training stopped")
    assert "iteration 76" in err[0] and "[2]" in err[0]
    assert "last good checkpoint (iteration 75)" in err[0]
    manifest = json.loads((out / "checkpoint.json").read_text())
    assert manifest["iteration"] == 75
    assert not (out / "population.npz").exists() and not (out / "summary.json").exists()
    state, _ = ckpt.load_checkpoint(
        out, R.state_like(trainer, Pop.pair_keys(0, 3), game.conditions())
    )
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(state))
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == [25, 50, 75]


BAD_ARMS = {
    "malformed.xml": ("<mujoco><worldbody><body>", "malformed MJCF"),
    "collides.xml": (
        '<mujoco><worldbody><body><joint name="j" type="hinge"/><geom size="0.1"/></body>'
        '</worldbody><actuator><motor joint="j" ctrlrange="-1 1"/></actuator></mujoco>',
        "contacts break gradients",
    ),
    "limits.xml": (
        '<mujoco><option><flag contact="disable"/></option><worldbody><body>'
        '<joint name="j" type="hinge" range="-1 1" limited="true"/><geom size="0.1"/></body>'
        '</worldbody><actuator><motor joint="j" ctrlrange="-1 1"/></actuator></mujoco>',
        "joint limits",
    ),
    "noactuator.xml": (
        '<mujoco><option><flag contact="disable"/></option><worldbody><body>'
        '<joint name="j" type="hinge"/><geom size="0.1"/></body></worldbody></mujoco>',
        "no actuators",
    ),
}


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--set", "n_intent=4"], "unknown config key 'n_intent'"),
        (["--set", "n_intents=many"], "'n_intents' must be int, got 'many'"),
        (["--set", "n_intents=1"], "n_intents=1: need at least 2 intents"),
        (["--set", "batch_size=0"], "batch_size=0: must be a positive integer"),
        (["--set", "horizon=-3"], "horizon=-3: must be a positive integer"),
        (["--set", "sigma_pos=-1.0"], "sigma_pos=-1.0: must be >= 0"),
        (["--set", "sigma_action=inf"], "sigma_action=inf: must be a finite number"),
        (["--set", "energy_weight=-0.1"], "energy_weight=-0.1: must be >= 0"),
        (["--set", "checkpoint_every=30"], "checkpoint_every=30: must be 0 or a positive multiple"),
        (["--set", "iterations=140"], "iterations=140 is not a multiple of log_every=25"),
        (["--set", "noequals"], "is not key=value"),
        (["--set", "arm=missing.xml"], "MJCF file not found"),
        (["--set", "arm=arm7"], "no bundled arm named 'arm7'"),
        (["--arm", "malformed.xml"], "malformed MJCF"),
        (["--arm", "collides.xml"], "contacts break gradients"),
        (["--arm", "limits.xml"], "joint limits"),
        (["--arm", "noactuator.xml"], "no actuators"),
        (["--config", "nope.toml"], "config file not found"),
        (["--config", "bad.toml"], "is not valid TOML"),
    ],
)
def test_bad_train_input_is_one_line_exit_2(tmp_path, capsys, args, needle):
    for name, (text, _) in BAD_ARMS.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "bad.toml").write_text("n_intents = = 3\n")
    if args[0] == "--arm":
        args = ["--set", f"arm={tmp_path / args[1]}"]
    if args[0] == "--config":
        args = ["--config", str(tmp_path / args[1])]
    else:
        args = ["--config", str(TINY), *args]
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "--out", str(out), *args])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mjcomm: error:") and needle in err[0], err
    assert not out.exists()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["train", "--config", str(TINY)], "train needs --out DIR"),
        (["train", "--resume", "{empty}"], "not an mjcomm run (no config.json)"),
        (["train", "--resume", "{run}"], "the run is complete"),
        (["train", "--resume", "{run}", "--set", "iterations=50"], "drop --config/--set"),
        (["train", "--resume", "{run}", "--force"], "--resume and --force contradict"),
        (["train", "--config", str(TINY), "--out", "{run}"], "--resume to continue it"),
        (["eval", "{empty}"], "not an mjcomm run"),
        (["eval", "{missing}"], "not an mjcomm run"),
        (["render", "{empty}"], "not an mjcomm run"),
        (["report", "{empty}"], "not an mjcomm run"),
        (["render", "{run}", "--pairs", "7"], "--pairs '7': indices must be in 0..2"),
        (["render", "{run}", "--size", "320x241"], "must be even"),
        (["render", "{run}", "--camera", "top", "--out", "{empty}/r"], "the arm has cameras"),
    ],
)
def test_bad_run_directories_are_one_line_exit_2(tiny_run, tmp_path, capsys, args, needle):
    (tmp_path / "empty").mkdir()
    paths = {"empty": tmp_path / "empty", "run": tiny_run, "missing": tmp_path / "missing"}
    args = [a.format(**{k: str(v) for k, v in paths.items()}) for a in args]
    before = sorted(p.name for p in tiny_run.iterdir())
    with pytest.raises(SystemExit) as info:
        cli.main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mjcomm: error:") and needle in err[0], err
    assert sorted(p.name for p in tiny_run.iterdir()) == before


def test_force_replaces_an_earlier_run_but_keeps_other_files(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    for name in ("config.json", "eval.json", "checkpoint-00000025.npz", "notes.txt"):
        (out / name).write_text("old")
    (out / "report").mkdir()
    R.prepare_out_dir(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_checkpoint_survives_a_kill_between_its_two_files(tmp_path):
    """A new array file without its manifest (killed in between) leaves the previous
    checkpoint intact and loadable."""
    tree = {"a": np.arange(3.0), "b": np.ones((2, 2), np.int32)}
    ckpt.save_checkpoint(tmp_path, 25, tree, {"config_hash": "x"})
    (tmp_path / "checkpoint-00000050.npz").write_bytes(b"half a file")
    loaded, manifest = ckpt.load_checkpoint(tmp_path, tree)
    assert manifest["iteration"] == 25
    np.testing.assert_array_equal(loaded["a"], tree["a"])
    assert loaded["b"].dtype == np.int32
    with pytest.raises(ckpt.CheckpointError, match="has shape"):
        ckpt.load_checkpoint(tmp_path, {"a": np.arange(4.0), "b": tree["b"]})


def test_stored_files_get_the_umask_mode_and_the_umask_is_never_changed(tmp_path, monkeypatch):
    """Atomic writes create their temporary file with mode 0o666 (the kernel applies the umask,
    as for a plain open) and never call os.umask, which would change it for every thread."""
    mask = 0o027
    previous = os.umask(mask)
    calls = []
    try:
        monkeypatch.setattr(os, "umask", lambda *a: calls.append(a) or mask)
        ckpt.atomic_write_json(tmp_path / "a.json", {"x": 1})
        ckpt.save_pytree(tmp_path, "p", {"w": np.ones(3)})
    finally:
        monkeypatch.undo()
        os.umask(previous)
    assert calls == []
    for name in ("a.json", "p.npz", "p.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~mask, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "p.json", "p.npz"]


def test_git_commit_is_dirty_for_code_changes_but_not_for_committed_results(tmp_path, monkeypatch):
    """A hand-built checkpoint: a change to a tracked file of the code marks the commit
    ``+dirty``; a change under eval/results (a recipe rewriting its committed leaderboard) and
    an untracked file do not."""
    monkeypatch.delenv("MJCOMM_COMMIT", raising=False)
    src = tmp_path / "mjcomm" / "core"
    src.mkdir(parents=True)
    (src / "code.py").write_text("x = 1\n")
    results = tmp_path / "eval" / "results"
    results.mkdir(parents=True)
    (results / "table.md").write_text("| a |\n")

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "start")
    head = subprocess.run(
        ["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    assert ckpt.git_commit(src) == head
    (results / "table.md").write_text("| a |\n| b |\n")
    (tmp_path / "untracked.txt").write_text("new\n")
    assert ckpt.git_commit(src) == head
    (src / "code.py").write_text("x = 2\n")
    assert ckpt.git_commit(src) == head + "+dirty"
    monkeypatch.setenv("MJCOMM_COMMIT", "abc123")
    assert ckpt.git_commit(src) == "abc123"
