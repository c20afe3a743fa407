"""What a new user runs first: the config `mjcomm quickstart` trains, trained from the command
line exactly as bundled, lifts every pair's self-play well above the majority baseline."""

import json

from mjcomm.core import config as C

from .conftest import mjcomm_cli


def test_the_quickstart_config_trains_and_lifts_self_play(tmp_path):
    config = C.bundled_config_path("quick")
    out = tmp_path / "quick"
    mjcomm_cli("train", "--config", config, "--out", out, "--quiet")
    summary = json.loads((out / "summary.json").read_text())
    base = summary["majority_baseline"]
    assert abs(base - 0.4380) < 1e-3  # N = 5 Zipf intents: p_0 = 1 / H_5
    sp = summary["sp_accuracy"]  # fresh episodes, eval_batch_size per pair
    assert len(sp) == C.load_config(config).population_size
    assert min(sp) > base + 0.2, (sp, base)
