"""Sharding the population over devices: 4 forced CPU devices in a subprocess."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mjcomm.core import sharding as S

from .conftest import TINY

SCRIPT = r"""
import os, sys
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_force_host_platform_device_count=4")
from pathlib import Path
import mjcomm, jax
from mjcomm.core.programs import enable_compilation_cache
enable_compilation_cache()
from mjcomm.core import config as C
from mjcomm.game import rules as G
from mjcomm.training import population as Pop
from mjcomm.training import run as R
from mjcomm.physics.arm import load_arm
assert jax.device_count() == 4, jax.devices()
tiny, out = sys.argv[1], Path(sys.argv[2])
cfg = C.load_config(tiny)  # devices = 0: all devices whose count divides P = 3, i.e. 3
game = G.make_game(load_arm(cfg.arm), cfg)
trainer = Pop.make_trainer(game)
summary = R.train_run(cfg, out / "sharded", progress=False, trainer=trainer)
assert summary["devices"] == 3, summary["devices"]

class Stop(Exception):
    pass

calls = {"n": 0}
def stop_after_three(state):
    calls["n"] += 1
    if calls["n"] == 4:
        raise Stop  # as if the process died after the checkpoint at iteration 75
    return trainer.step(state)

broken = trainer._replace(step=stop_after_three)
try:
    R.train_run(cfg, out / "resumed", progress=False, trainer=broken)
except Stop:
    pass
R.train_run(None, out / "resumed", resume=True, progress=False, trainer=trainer)
print("OK")
"""


def _arrays(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _metrics(run):
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded")
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(TINY), str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        env=dict(os.environ),
    )
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stderr[-3000:]
    return out


def test_sharded_training_equals_one_device(sharded, tiny_run):
    """The same seed on 3 devices and on 1: the same per-pair parameters and metrics, to float
    tolerance (XLA may fuse the per-device slices differently from the whole batch)."""
    a, b = _arrays(tiny_run / "population.npz"), _arrays(sharded / "sharded" / "population.npz")
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-4, atol=1e-5, err_msg=k)
    for ra, rb in zip(_metrics(tiny_run), _metrics(sharded / "sharded"), strict=True):
        assert ra["iteration"] == rb["iteration"]
        for key in ("loss", "energy", "sp_eval", "cp_eval"):
            if ra.get(key) is not None:
                np.testing.assert_allclose(rb[key], ra[key], rtol=1e-4, atol=1e-4, err_msg=key)
    summary = json.loads((sharded / "sharded" / "summary.json").read_text())
    assert summary["devices"] == 3


def test_checkpoint_resume_under_sharding_is_exact(sharded):
    a, b = sharded / "sharded", sharded / "resumed"
    assert json.loads((b / "config.json").read_text())["resumed"][0]["from_iteration"] == 75
    assert (a / "metrics.jsonl").read_text() == (b / "metrics.jsonl").read_text()
    pa, pb = _arrays(a / "population.npz"), _arrays(b / "population.npz")
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)


def test_device_count_rules(monkeypatch):
    monkeypatch.setattr(S.jax, "device_count", lambda: 4)
    assert S.device_count(0, 10) == 2  # the most devices (<= 4) that divide P = 10
    assert S.device_count(0, 12) == 4 and S.device_count(0, 3) == 3
    assert S.device_count(2, 10) == 2
    with pytest.raises(S.ShardingError, match="only 4 device"):
        S.device_count(8, 16)
    with pytest.raises(S.ShardingError, match="does not divide population_size=10"):
        S.device_count(4, 10)
