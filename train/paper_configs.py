"""Writes the paper's experiment configs into train/configs/ (run once; the files are committed).

Bullard et al. (appendix "Experimental Setup"): populations of 10 pairs, batch 1024 intents,
T = 5, noise sigma_p = 2 ft (0.6096 m) and sigma_r = 0.4 rad, learning rate 1e-3.

- paper_n10_{uniform,zipf,uniform_energy}.toml: the four conditions' learning curves (N = 10);
  the fourth condition (Zipf + energy) is paper_n10_traj_nocurr.toml.
- paper_n{2,5,10}_{traj,energy}_{nocurr,curr}.toml: the external-observer tables, Zipf + energy,
  receivers trained on the trajectory or on the energy, without or with the torque curriculum.
- beyond_n{2,5,10}_{traj,energy}.toml: beyond the paper, the observer experiments without the
  torque curriculum trained with mjcomm's frequency-ordered method (intents added in order of
  frequency, action noise as a joint disturbance; docs/grounding.md).

Usage: python train/paper_configs.py
"""

from pathlib import Path

HERE = Path(__file__).resolve().parent / "configs"

COMMON = dict(
    population_size=10,
    batch_size=1024,
    horizon=5,
    substeps=6,
    iterations=2000,
    log_every=50,
    eval_batch_size=4096,
    # the physics step run batch-last (mjcomm.physics.batchlast): on one H100 it trains the whole
    # reproduction grid 2.4x faster than linalg = "xla" and changes float rounding only
    linalg="fused_batch_last",
)
ENERGY = 0.5
CURRICULUM = 500


def write(name: str, comment: str, values: dict) -> None:
    lines = [
        f"# {comment}",
        "# Written by train/paper_configs.py; paper scale (10 pairs, batch 1024, T = 5).",
    ]
    if name.startswith("beyond_"):
        lines[1] = lines[1].replace("paper scale", "the paper's scale")
    for k, v in {**values, **COMMON}.items():
        lines.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
    (HERE / f"{name}.toml").write_text("\n".join(lines) + "\n")


def main() -> None:
    for dist, weight, label in [
        ("uniform", 0.0, "uniform"),
        ("zipf", 0.0, "zipf"),
        ("uniform", ENERGY, "uniform_energy"),
    ]:
        write(
            f"paper_n10_{label}",
            f"Learning curves, N = 10, condition: {label.replace('_', ' + ')}.",
            dict(
                n_intents=10,
                distribution=dist,
                energy_weight=weight,
                receiver_input="trajectory",
                curriculum_iterations=0,
                action_noise="command",
            ),
        )
    for n in (2, 5, 10):
        for inp, short in (("trajectory", "traj"), ("energy", "energy")):
            for curr, cname in ((0, "nocurr"), (CURRICULUM, "curr")):
                write(
                    f"paper_n{n}_{short}_{cname}",
                    f"External-observer table, N = {n}, Zipf + energy, receivers read the {inp}, "
                    + ("torque curriculum." if curr else "no curriculum."),
                    dict(
                        n_intents=n,
                        distribution="zipf",
                        energy_weight=ENERGY,
                        receiver_input=inp,
                        curriculum_iterations=curr,
                        action_noise="command",
                    ),
                )
            write(
                f"beyond_n{n}_{short}",
                f"Beyond the paper: N = {n}, Zipf + energy, receivers read the {inp}, "
                "intents added in order of frequency, action noise as a joint disturbance.",
                dict(
                    n_intents=n,
                    distribution="zipf",
                    energy_weight=ENERGY,
                    receiver_input=inp,
                    curriculum_iterations=0,
                    action_noise="disturbance",
                    intent_curriculum="frequency",
                ),
            )


if __name__ == "__main__":
    main()
