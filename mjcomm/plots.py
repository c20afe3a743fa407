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
