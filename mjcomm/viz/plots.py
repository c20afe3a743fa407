"""Figures (matplotlib, PNG, headless Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def discrete_condition_figure(result: dict, condition: str, path: Path, n_pairs: int = 2) -> None:
    """The paper's discrete-domain figure for one condition: for the first ``n_pairs`` pairs of
    seed 0, the sender policy pi(a|i), the receiver policy rho(i|a), and p(predicted | true) in
    self-play and in cross-play (that sender with every other receiver, averaged)."""
    plt = _pyplot()
    views = result["conditions"][condition]["seed0"]
    energies = result["energies"]
    n_pairs = min(n_pairs, len(views["sender_policy"]))
    fig, axes = plt.subplots(n_pairs, 4, figsize=(15, 3.2 * n_pairs), squeeze=False)
    panels = [
        ("sender_policy", "sender π(action | intent)", "action (energy)", "intent"),
        ("receiver_policy", "receiver ρ(intent | action)", "intent", "action (energy)"),
        ("sp_confusion", "SP p(predicted | true)", "predicted", "true"),
        ("cp_confusion", "CP p(predicted | true)", "predicted", "true"),
    ]
    for row in range(n_pairs):
        for col, (key, title, xlabel, ylabel) in enumerate(panels):
            ax = axes[row][col]
            m = np.asarray(views[key][row])
            im = ax.imshow(m, vmin=0, vmax=1, cmap="viridis", aspect="auto")
            ax.set_title(f"pair {row}: {title}", fontsize=9)
            ax.set_xlabel(xlabel, fontsize=8)
            ax.set_ylabel(ylabel, fontsize=8)
            if key == "sender_policy":
                ax.set_xticks(range(len(energies)), [f"{e:g}" for e in energies], fontsize=7)
            if key == "receiver_policy":
                ax.set_yticks(range(len(energies)), [f"{e:g}" for e in energies], fontsize=7)
            fig.colorbar(im, ax=ax, fraction=0.046)
    c = result["conditions"][condition]
    fig.suptitle(
        f"task {result['task']}, {condition.replace('_', ' + ')}: SP {c['sp_mean']:.2f}, "
        f"CP {c['cp_mean']:.2f} ± {c['cp_std_over_seeds']:.2f} (mean over seeds ± std)",
        fontsize=11,
    )
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def _save(fig, path: Path) -> None:
    """Writes the PNG under a temporary name, then renames it (no half-written files)."""
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)


def _protocol(lines: list[dict]) -> list[dict]:
    return [r for r in lines if r["phase"] == "protocol"]


def _nan(rows) -> np.ndarray:
    return np.asarray([[np.nan if v is None else v for v in row] for row in rows], float)


def learning_curves(runs: dict[str, list[dict]], baseline: float | None, path: Path) -> None:
    """SP and CP over protocol training, one line per run (mean over pairs, band: ± std).

    Args:
        runs: {label: metrics.jsonl records}. SP and CP come from the fresh-episode cross-play
            matrix logged at every ``log_every`` (``sp_eval``, ``cp_eval``); runs logged without
            it fall back to the training-batch ``sp_accuracy`` and have no CP line.
        baseline: majority baseline drawn as a dashed line (None: not drawn).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for name, lines in runs.items():
        lines = _protocol(lines)
        if not lines:
            continue
        it = np.asarray([r["iteration"] for r in lines])
        have_eval = all(r.get("sp_eval") is not None for r in lines)
        sp = _nan([r["sp_eval"] if have_eval else r["sp_accuracy"] for r in lines])
        for ax, values in ((axes[0], sp),) + (
            ((axes[1], _nan([r["cp_eval"] for r in lines])),) if have_eval else ()
        ):
            mean, std = np.nanmean(values, axis=1), np.nanstd(values, axis=1)
            (line,) = ax.plot(it, mean, label=name)
            ax.fill_between(it, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    for ax, title in zip(axes, ("self-play (SP)", "cross-play (CP)"), strict=True):
        if baseline is not None:
            ax.axhline(baseline, color="k", ls="--", lw=1, label="majority baseline")
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (mean over pairs ± std)")
    axes[1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def crossplay_heatmap(matrix, baseline: float, path: Path) -> None:
    """The P x P accuracy matrix (row: sender i, column: receiver j), values written in."""
    plt = _pyplot()
    m = np.asarray(matrix, float)
    p = m.shape[0]
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * p, 0.6 + 0.5 * p))
    im = ax.imshow(m, vmin=0, vmax=1, cmap="viridis")
    for i in range(p):
        for j in range(p):
            ax.text(
                j,
                i,
                f"{m[i, j]:.2f}",
                ha="center",
                va="center",
                fontsize=7,
                color="white" if m[i, j] < 0.6 else "black",
            )
    ax.set_xlabel("receiver j")
    ax.set_ylabel("sender i")
    ax.set_xticks(range(p))
    ax.set_yticks(range(p))
    off = m[~np.eye(p, dtype=bool)]
    ax.set_title(
        f"SP {np.mean(np.diag(m)):.2f}, CP {off.mean():.2f} (baseline {baseline:.2f})", fontsize=9
    )
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def energy_distributions(mean, std, path: Path, max_pairs: int = 10) -> None:
    """Per pair, a Gaussian N(mean, std) of each intent's energy Phi (the paper's figure)."""
    plt = _pyplot()
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    p, n = mean.shape
    p = min(p, max_pairs)
    cols = min(p, 5)
    rows = (p + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        if k >= p:
            ax.axis("off")
            continue
        s = np.maximum(std[k], 1e-6 * max(1.0, np.abs(mean[k]).max()))
        lo, hi = np.min(mean[k] - 3 * s), np.max(mean[k] + 3 * s)
        x = np.linspace(lo, hi, 400)
        for i in range(n):
            y = np.exp(-0.5 * ((x - mean[k, i]) / s[i]) ** 2) / (s[i] * np.sqrt(2 * np.pi))
            ax.plot(x, y, color=cmap(i / max(n - 1, 1)), label=f"intent {i}")
        ax.set_title(f"pair {k}", fontsize=9)
        ax.set_xlabel("energy Φ", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(
        "energy per intent, N(mean, std) over episodes (intent 0 most frequent)", fontsize=10
    )
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def energy_over_training(lines: list[dict], path: Path) -> None:
    """Mean energy of each intent over training (mean over pairs; curriculum shaded)."""
    plt = _pyplot()
    it = np.asarray([r["iteration"] for r in lines])
    epi = np.asarray([_nan(r["energy_per_intent"]) for r in lines])  # (L, P, N)
    mean = np.nanmean(epi, axis=1)
    n = mean.shape[1]
    cmap = plt.get_cmap("viridis")
    fig, ax = plt.subplots(figsize=(6.5, 4))
    curriculum = [r["iteration"] for r in lines if r["phase"] == "curriculum"]
    if curriculum:
        ax.axvspan(0, max(curriculum), color="0.9", label="torque curriculum")
    for i in range(n):
        ax.plot(it, mean[:, i], color=cmap(i / max(n - 1, 1)), label=f"intent {i}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean energy Φ (mean over pairs)")
    ax.set_yscale("log")
    ax.set_title("energy per intent over training (intent 0 most frequent)", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)
