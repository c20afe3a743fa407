"""Headless clips of the gestures of a trained population: MP4, GIF, grid clip, snapshot strips.

The states drawn are the ones MJX produced for that sender and intent: `gesture_states` rolls
every chosen sender out once per chosen intent (action noise from a fixed key, as in training)
and keeps qpos after every physics step, so a clip plays at the physics rate (T * k frames plus
the start pose, `mjcomm.core.config.Config.start_pose`). Clips shorter than `MIN_FRAMES` are
resampled by linear interpolation of qpos (exact for the hinge joints of the bundled arm).
Frames are drawn with MuJoCo's offscreen renderer (``MUJOCO_GL=egl``, or ``osmesa``; see
`mjcomm`), which is closed explicitly.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjcomm.core.programs import AheadOfTime
from mjcomm.game import episodes as E
from mjcomm.game import rules as G

MIN_FRAMES = 30
"""Fewest frames a clip has; shorter rollouts are interpolated up to this."""

STRIP_FRAMES = (1, 6, 12, 18, 24, 30)
"""The paper's snapshot strip: these frames (1-based) of a 30-frame clip."""


class RenderError(RuntimeError):
    """No OpenGL backend could draw a frame; the message says what to install or set."""


def start_gestures(game: G.Game) -> AheadOfTime:
    """Traces the rollout program of `gesture_states` (the game's
    `mjcomm.game.episodes.episodes_program`, which its evaluation shares) for the game's population
    and compiles it on a background thread (e.g. beside the training); returns the program, to
    pass to `render_population` (or `mjcomm.viz.report.write_report`) as ``program``."""
    from mjcomm.training import run as R

    return E.start_episodes(game, R.population_like(game).sender)


def gesture_states(
    game: G.Game,
    sender: Any,
    intents: jax.Array,
    key: jax.Array,
    program: AheadOfTime | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rolls out each sender once per intent and returns what the simulator produced.

    The episodes are those of `mjcomm.game.rules.generate` with ``key`` for every sender, played in
    the game's rollout program (`mjcomm.game.episodes.episodes_program`, padded to its shapes).

    Args:
        game: the game.
        sender: sender parameters with a leading (S,) axis (the chosen pairs, S <= P).
        intents: (I,) int32 intents.
        key: PRNG key of the action noise (the same for every sender).
        program: ``game``'s rollout program, or one built ahead for a game of the same arm and
            config (`start_gestures`); None: ``game``'s own.

    Returns:
        qpos (S, I, 1 + T * k, nq): the start pose, then qpos after every physics step;
        energy (S, I): Phi of each episode.
    """
    n_chosen = jax.tree_util.tree_leaves(sender)[0].shape[0]
    n_pairs = max(game.config.population_size, n_chosen)
    padded = jax.tree_util.tree_map(
        lambda x: x[np.minimum(np.arange(n_pairs), n_chosen - 1)], sender
    )
    intents, noise = E.gesture_draws(game, jnp.asarray(intents, jnp.int32), key, n_pairs)
    rec = E.record(game, padded, intents, noise, program)
    sub = np.asarray(rec.substep_qpos[:n_chosen], np.float64)  # (S, I, T, k, nq)
    flat = sub.reshape(*sub.shape[:2], -1, sub.shape[-1])
    start, _ = game.arm.start_pose(game.config.start_pose)
    start = np.broadcast_to(start, (*flat.shape[:2], 1, flat.shape[-1]))
    return np.concatenate([start, flat], axis=2), np.asarray(rec.energy[:n_chosen], np.float64)


def resample(qpos: np.ndarray, n_frames: int) -> np.ndarray:
    """(F, nq) -> (max(F, n_frames), nq): linear interpolation in time if F < n_frames."""
    f = qpos.shape[0]
    if f >= n_frames:
        return qpos
    src = np.linspace(0.0, f - 1.0, n_frames)
    lo = np.floor(src).astype(int)
    hi = np.minimum(lo + 1, f - 1)
    w = (src - lo)[:, None]
    return (1.0 - w) * qpos[lo] + w * qpos[hi]


class FrameRenderer(contextlib.AbstractContextManager):
    """MuJoCo's offscreen renderer for one arm; use as a context manager (it is closed on exit).

    ``render(qpos)`` -> (height, width, 3) uint8 image of the arm at ``qpos`` from ``camera``,
    lit without shadows (they cost over 90% of a frame in software OpenGL).
    """

    def __init__(self, mj_model: mujoco.MjModel, width: int, height: int, camera: str):
        if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            names = [mj_model.camera(i).name for i in range(mj_model.ncam)]
            raise RenderError(f"--camera {camera!r}: the arm has cameras {names}")
        self.model, self.camera = mj_model, camera
        self.data = mujoco.MjData(mj_model)
        try:
            self._renderer = mujoco.Renderer(mj_model, height=height, width=width)
        except Exception as e:  # noqa: BLE001 (GL backends raise many kinds)
            backend = os.environ.get("MUJOCO_GL", "default")
            raise RenderError(
                f"cannot open an OpenGL context (MUJOCO_GL={backend}): "
                f"{str(e).splitlines()[0] if str(e) else type(e).__name__}; install EGL "
                "(libegl1, Mesa) or OSMesa (libosmesa6) and set MUJOCO_GL=egl or osmesa"
            ) from None
        # no shadow maps: with software OpenGL (Mesa's llvmpipe, as on headless machines) a
        # 320 x 240 frame took 104 ms with them and 8.5 ms without, on 2 CPU cores
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0

    def render(self, qpos: np.ndarray) -> np.ndarray:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)  # cameras and lights follow the bodies
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._renderer.close()

    def __exit__(self, *exc) -> None:
        self.close()


def label(frame: np.ndarray, text: str) -> np.ndarray:
    """The frame with ``text`` on a dark band at its top-left."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    box = draw.textbbox((4, 2), text)
    draw.rectangle((0, 0, box[2] + 4, box[3] + 3), fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(img)


def _tmp_like(path: Path) -> Path:
    from mjcomm.core.checkpoint import temporary_beside

    return temporary_beside(path, path.suffix)


VIDEO_CODECS = {
    ".mp4": {"codec": "libx264", "quality": 8},
    ".webm": {
        "codec": "libvpx-vp9",
        "quality": None,
        "output_params": ["-b:v", "0", "-crf", "31", "-deadline", "good", "-cpu-used", "5"],
    },
}
"""How each video kind is encoded (imageio-ffmpeg's own ffmpeg): H.264 MP4, which most players
show, and VP9 WebM, which every Chromium build plays (Debian's has no H.264 decoder)."""


def write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    """(F, H, W, 3) uint8 to an MP4 (H.264) or WebM (VP9) by the suffix of ``path``
    (`VIDEO_CODECS`), through imageio-ffmpeg, written atomically; H, W even."""
    import imageio.v2 as iio

    path = Path(path)
    if path.suffix not in VIDEO_CODECS:
        raise ValueError(f"{str(path)!r}: write a video as one of {sorted(VIDEO_CODECS)}")
    path, tmp = Path(path), _tmp_like(Path(path))
    try:
        with warnings.catch_warnings():
            # ffmpeg runs as a subprocess; JAX warns about every fork, harmlessly here
            warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
            writer = iio.get_writer(
                tmp,
                format="FFMPEG",
                fps=fps,
                pixelformat="yuv420p",
                macro_block_size=2,
                **VIDEO_CODECS[path.suffix],
            )
            with writer:
                for frame in frames:
                    writer.append_data(frame)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_gif(path: Path, frames: np.ndarray, fps: float) -> None:
    """(F, H, W, 3) uint8 to a looping GIF, written atomically."""
    import imageio.v3 as iio

    path, tmp = Path(path), _tmp_like(Path(path))
    try:
        iio.imwrite(tmp, frames, extension=".gif", duration=1000.0 / fps, loop=0)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_png(path: Path, image: np.ndarray) -> None:
    import imageio.v3 as iio

    path, tmp = Path(path), _tmp_like(Path(path))
    try:
        iio.imwrite(tmp, image, extension=".png")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _shrink(frame: np.ndarray, factor: int) -> np.ndarray:
    h, w = frame.shape[0] // factor * factor, frame.shape[1] // factor * factor
    f = frame[:h, :w].reshape(h // factor, factor, w // factor, factor, 3)
    return f.mean(axis=(1, 3)).astype(np.uint8)


class _Encoder:
    """Writes clips (`write_video` for each of `VIDEO_CODECS`, then `write_gif`) on worker
    threads; leaving its ``with`` block waits for every clip submitted (and raises the first
    error). It can be entered again."""

    def __init__(self, fps: float):
        self.fps = fps
        self._pool: ThreadPoolExecutor | None = None
        self._pending: list[Future] = []

    def __enter__(self) -> _Encoder:
        self._pool = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2))
        return self

    def submit(self, out: Path, stem: str, frames: np.ndarray) -> None:
        def write() -> None:
            for suffix in VIDEO_CODECS:
                write_video(out / f"{stem}{suffix}", frames, self.fps)
            write_gif(out / f"{stem}.gif", frames, self.fps)

        self._pending.append(self._pool.submit(write))

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True)
        pending, self._pending = self._pending, []
        for done in pending:
            done.result()


def render_population(
    game: G.Game,
    sender: Any,
    pairs: list[int],
    intents: list[int],
    out: Path,
    *,
    key: jax.Array,
    width: int = 320,
    height: int = 240,
    camera: str = "front",
    fps: float | None = None,
    program: AheadOfTime | None = None,
) -> dict:
    """Renders every chosen pair's sender for every chosen intent into ``out``.

    Writes per (pair p, intent i) ``pair{p}_intent{i}.mp4``, ``.webm`` and ``.gif``;
    ``grid.mp4``, ``grid.webm`` and ``grid.gif`` (rows: pairs, columns: intents, half-size
    labelled cells); per pair ``strip_pair{p}.png`` (rows: intents, columns: frames
    `STRIP_FRAMES` of a 30-frame resampling of the clip, the paper's snapshot strip).

    Args:
        sender: sender parameters of the whole population (leading (P,) axis).
        pairs, intents: which to render.
        fps: clip frame rate; None plays in real time (1 / physics timestep).
        program: the rollout program built ahead (`start_gestures`); None: ``game``'s own.

    Returns:
        The manifest (also written as ``out/render.json``): files, frames, fps, energies.
    """
    from mjcomm.core import checkpoint as ckpt

    out = Path(out)
    chosen = jax.tree_util.tree_map(lambda x: x[np.asarray(pairs)], sender)
    qpos, phi = gesture_states(game, chosen, jnp.asarray(intents), key, program)
    n_frames = max(qpos.shape[2], MIN_FRAMES)
    fps = float(fps or 1.0 / game.arm.timestep)
    cells: dict[tuple[int, int], np.ndarray] = {}
    files = []
    # rendering stays on this thread (its GL context); each clip's three files are encoded on
    # worker threads meanwhile (ffmpeg processes and Pillow), the same files as one by one
    encoder = _Encoder(fps)
    with encoder, FrameRenderer(game.arm.mj_model, width, height, camera) as renderer:
        for a, p in enumerate(pairs):
            for b, i in enumerate(intents):
                states = resample(qpos[a, b], n_frames)
                frames = np.stack([renderer.render(q) for q in states])
                cells[(p, i)] = frames
                text = f"pair {p} intent {i}  energy {phi[a, b]:.3g}"
                clip = np.stack([label(f, text) for f in frames])
                stem = f"pair{p}_intent{i}"
                encoder.submit(out, stem, clip)
                files += [f"{stem}{suffix}" for suffix in VIDEO_CODECS] + [f"{stem}.gif"]
            write_png(out / f"strip_pair{p}.png", _strip(cells, p, intents, n_frames))
            files.append(f"strip_pair{p}.png")
    grid = _grid(cells, pairs, intents, n_frames)
    with encoder:
        encoder.submit(out, "grid", grid)
    files += [f"grid{suffix}" for suffix in VIDEO_CODECS] + ["grid.gif"]
    manifest = {
        "pairs": list(pairs),
        "intents": list(intents),
        "frames": int(n_frames),
        "physics_frames": int(qpos.shape[2]),
        "fps": fps,
        "camera": camera,
        "size": [width, height],
        "grid_size": [int(grid.shape[2]), int(grid.shape[1])],
        "energy": phi.tolist(),
        "files": files,
        "notes": "Each clip shows the start pose, then qpos after every physics step of one "
        "episode MJX simulated for that sender and intent (action noise from the render key); "
        "clips with fewer than 30 states are linearly interpolated to 30 frames.",
    }
    ckpt.atomic_write_json(out / "render.json", manifest)
    return manifest


def _strip(cells: dict, p: int, intents: list[int], n_frames: int) -> np.ndarray:
    """(H * intents, W * len(STRIP_FRAMES), 3) pair ``p``'s strip: a row per intent of the
    frames `STRIP_FRAMES` of its clip resampled to 30."""
    rows = []
    for i in intents:
        thirty = np.stack(
            [cells[(p, i)][j] for j in np.round(np.linspace(0, n_frames - 1, 30)).astype(int)]
        )
        picks = [label(thirty[j - 1], f"intent {i} frame {j}") for j in STRIP_FRAMES]
        rows.append(np.concatenate(picks, axis=1))
    return np.concatenate(rows, axis=0)


def _grid(cells: dict, pairs: list[int], intents: list[int], n_frames: int) -> np.ndarray:
    """(frames, H/2 * pairs, W/2 * intents, 3) every clip at half size, a row per pair."""
    grid = []
    for t in range(n_frames):
        rows = []
        for p in pairs:
            row = [label(_shrink(cells[(p, i)][t], 2), f"p{p} i{i}") for i in intents]
            rows.append(np.concatenate(row, axis=1))
        grid.append(np.concatenate(rows, axis=0))
    return np.stack(grid)
