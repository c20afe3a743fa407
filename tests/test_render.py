"""Headless rendering, clip files, plots and the HTML report (checked in headless Chromium)."""

import html
import html.parser
import json
import re
import shutil
from pathlib import Path

import imageio.v2 as iio2
import imageio.v3 as iio
import jax
import numpy as np
import pytest

from mjcomm import cli
from mjcomm.training import run as R
from mjcomm.viz import render

from .conftest import headless


def test_frames_are_not_blank_and_follow_the_state(arm):
    with render.FrameRenderer(arm.mj_model, 160, 120, "front") as r:
        rest = r.render(arm.mj_model.qpos0)
        moved_q = arm.mj_model.qpos0.copy()
        moved_q[0] = 1.2
        moved = r.render(moved_q)
        again = r.render(arm.mj_model.qpos0)
    assert rest.shape == (120, 160, 3) and rest.dtype == np.uint8
    assert rest.std() > 20 and len(np.unique(rest.reshape(-1, 3), axis=0)) > 50
    assert np.abs(rest.astype(int) - moved).mean() > 0.5
    np.testing.assert_array_equal(rest, again)


def test_resample_is_linear_and_keeps_the_ends():
    q = np.array([[0.0, 1.0], [1.0, 3.0], [2.0, 5.0]])
    out = render.resample(q, 5)
    np.testing.assert_allclose(out[:, 0], [0, 0.5, 1, 1.5, 2])
    np.testing.assert_allclose(out[:, 1], [1, 2, 3, 4, 5])
    assert render.resample(q, 2) is q


@pytest.fixture(scope="module")
def rendered(tiny_run, tmp_path_factory):
    game, params = R.load_population(tiny_run)
    out = tmp_path_factory.mktemp("render")
    manifest = render.render_population(
        game,
        params.sender,
        [0, 2],
        [0, 1, 2],
        out,
        key=jax.random.PRNGKey(3),
        width=160,
        height=120,
    )
    return game, out, manifest


def test_clips_decode_with_the_expected_frames_and_size(rendered):
    game, out, manifest = rendered
    c = game.config
    assert manifest["physics_frames"] == 1 + c.horizon * c.substeps  # 13: resampled to 30
    assert manifest["frames"] == render.MIN_FRAMES
    for p in (0, 2):
        for i in range(3):
            gif = iio.imread(out / f"pair{p}_intent{i}.gif", index=None)
            assert gif.shape[:3] == (30, 120, 160)
            for suffix in (".mp4", ".webm"):
                reader = iio2.get_reader(out / f"pair{p}_intent{i}{suffix}")
                assert reader.count_frames() == 30 and reader.get_meta_data()["size"] == (160, 120)
                frames = np.stack([f for f in reader])
                reader.close()
                assert frames.std() > 20
                # a moving sender: the first and last states differ on screen, in pixels that
                # change far beyond codec noise (the test arm's one thin link covers few)
                moved = np.abs(frames[0].astype(int) - frames[-1]).max(axis=-1) > 40
                assert moved.sum() >= 10, moved.sum()
                # the same clip in both codecs, up to compression
                np.testing.assert_allclose(frames.mean(), gif.mean(), atol=8)
    grid = iio.imread(out / "grid.gif", index=None)
    assert grid.shape[:3] == (30, 2 * 60, 3 * 80)
    strip = iio.imread(out / "strip_pair0.png")
    assert strip.shape[:2] == (3 * 120, 6 * 160)
    assert json.loads((out / "render.json").read_text())["files"] == manifest["files"]


def test_the_clip_shows_the_simulated_states(rendered, tiny_run):
    """Frame t of a clip is the frame of the state MJX produced at that time (no resampling
    at the ends: first is the rest pose, last the final physics state)."""
    game, out, _ = rendered
    _, params = R.load_population(tiny_run)
    sender = jax.tree_util.tree_map(lambda x: x[np.array([0])], params.sender)
    qpos, _ = render.gesture_states(game, sender, np.array([1]), jax.random.PRNGKey(3))
    gif = iio.imread(out / "pair0_intent1.gif", index=None)
    with render.FrameRenderer(game.arm.mj_model, 160, 120, "front") as r:
        last = r.render(qpos[0, 0, -1])
    # the label band covers the top rows; compare below it (GIF palette quantisation: tolerance)
    diff = np.abs(gif[-1, 20:].astype(int) - render.label(last, "x")[20:]).mean()
    assert diff < 3.0


def test_gestures_built_ahead_are_the_ones_built_after(tiny_run):
    """`start_gestures` compiles the report's rollouts for placeholders (beside the training,
    from the training's own game); run on a loaded population's senders they give the states
    `gesture_states` gives without it, and the call runs the program compiled ahead."""
    game, params = R.load_population(tiny_run)
    trained_game, _ = R.load_population(tiny_run)  # another Game object of the same run
    program = render.start_gestures(trained_game)
    sender = jax.tree_util.tree_map(lambda x: x[np.array([0, 2])], params.sender)
    key = jax.random.PRNGKey(3)
    ahead = render.gesture_states(game, sender, np.arange(3), key, program)
    assert program.started  # its own compile ran, no fallback to a fresh jit
    after = render.gesture_states(game, sender, np.arange(3), key)
    for a, b in zip(ahead, after, strict=True):
        np.testing.assert_array_equal(a, b)
    c = game.config
    assert ahead[0].shape == (2, 3, 1 + c.horizon * c.substeps, game.arm.mj_model.nq)


class _Refs(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("src", "href") and value:
                self.refs.append(value)


# Writes the video's state once a frame is decoded and it plays (the decoder runs in real time,
# so on a loaded machine that can take a while), or after 15 s of virtual time whatever it is.
VIDEO_PROBE = """<script>
(() => {
  const v = document.querySelector('video');
  let done = false;
  const write = () => {
    if (done) return;
    done = true;
    document.body.setAttribute('data-video', JSON.stringify({
      src: v.currentSrc, duration: v.duration, ready: v.readyState, width: v.videoWidth,
      played: v.played.length, error: v.error && v.error.code}));
  };
  const check = () => { if (v.readyState >= 2 && v.played.length >= 1) write(); };
  v.addEventListener('timeupdate', check);
  setInterval(check, 100);
  setTimeout(write, 15000);
})();
</script>"""


def test_report_opens_in_headless_chromium(tiny_evaluated, tmp_path, capsys):
    run_dir, _ = tiny_evaluated
    cli.main(["report", str(run_dir), "--pairs", "0,1", "--force"])
    assert "report written to" in capsys.readouterr().out
    index = run_dir / "report" / "index.html"
    page = index.read_text()
    for needle in (
        "majority baseline",
        "cross-play",
        "external observer",
        "learning_curves.png",
        "clips/grid.mp4",
        "snapshot strips",
    ):
        assert needle.lower() in page.lower(), needle
    parser = _Refs()
    parser.feed(page)
    assert len(parser.refs) >= 10
    for ref in parser.refs:
        target = index.parent / ref
        assert target.is_file(), ref
        if ref.endswith((".png", ".gif")):
            assert iio.imread(target, index=None).size > 0
    shot = tmp_path / "shot.png"
    proc = headless(
        tmp_path / "profile",
        "--hide-scrollbars",
        "--window-size=1200,1600",
        f"--screenshot={shot}",
        index.resolve().as_uri(),
    )
    assert shot.is_file(), proc.stderr[-2000:]
    img = iio.imread(shot)[..., :3]
    assert img.shape[0] >= 1000 and img.std() > 10  # not a blank page
    # the page's images were decoded by the browser: the top of the page is not only background
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    # the page's gesture video plays: its first source (VP9 WebM) is decoded, frames and all
    probe = index.with_name("probe.html")
    probe.write_text(page.replace("</body>", VIDEO_PROBE + "</body>"))
    uri = probe.resolve().as_uri()
    dom = headless(tmp_path / "profile2", "--dump-dom", uri, budget_ms=20000).stdout
    probe.unlink()
    found = re.search(r'data-video="([^"]*)"', dom)
    assert found, dom[-2000:]
    video = json.loads(html.unescape(found.group(1)))
    clips = json.loads((index.parent / "clips" / "render.json").read_text())
    assert video["src"].endswith("clips/grid.webm") and video["error"] is None, video
    assert video["ready"] >= 2 and video["played"] >= 1, video  # a frame decoded, playing
    assert video["width"] == clips["grid_size"][0], video
    np.testing.assert_allclose(video["duration"], clips["frames"] / clips["fps"], rtol=0.05)


def test_report_needs_a_finished_run(tmp_path, tiny_run, capsys):
    run = tmp_path / "unfinished"
    run.mkdir()
    shutil.copy(tiny_run / "config.json", run / "config.json")
    with pytest.raises(SystemExit) as info:
        cli.main(["report", str(run)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not finished" in err[0]
    assert not (run / "report").exists()
    assert sorted(Path(run).iterdir()) == [run / "config.json"]


def test_quickstart_ends_with_the_report(tmp_path, monkeypatch, capsys):
    """quickstart trains, evaluates, then writes the report and prints its path (the three
    steps replaced by recorders: each is tested on its own above and in test_cli)."""
    from mjcomm.cli import runs
    from mjcomm.viz import report

    calls = []
    summary = {"majority_baseline": 0.4, "sp_accuracy": [0.9], "energy_per_intent": None}
    monkeypatch.setattr(R, "train_run", lambda *a, **k: calls.append("train") or summary)
    monkeypatch.setattr(runs, "eval_run", lambda *a, **k: calls.append("eval") or {})
    monkeypatch.setattr(runs, "format_eval", lambda ev, title: "evaluation")

    def fake_report(run_dir, force, gestures=None):
        calls.append(("report", Path(run_dir), force))
        return Path(run_dir) / "report" / "index.html"

    monkeypatch.setattr(report, "write_report", fake_report)
    cli.main(["quickstart", "--out", str(tmp_path / "qs"), "--quiet"])
    assert calls == ["train", "eval", ("report", tmp_path / "qs", True)]
    assert f"report written to {(tmp_path / 'qs' / 'report' / 'index.html').resolve()}" in (
        capsys.readouterr().out
    )
