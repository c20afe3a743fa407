"""The paper's method under the method interface: senders and receivers learn together by
backpropagating the loss through the receiver and through MJX (SVG(inf)), with or without the
torque curriculum, and the frequency-ordered method (`docs/grounding.md`)."""

from __future__ import annotations

import dataclasses
import math

import jax

from mjcomm.core.config import Config, from_dict
from mjcomm.game import assignment
from mjcomm.game import rules as G
from mjcomm.game.agents import mlp_sender, receiver_logits
from mjcomm.methods.api import Agents, Task, register
from mjcomm.training import population

PAPER_EPISODES = 2500 * 1024
"""The paper's budget per pair: 2500 iterations (500 of them torque curriculum) of 1024 episodes."""


def budget_shape(episodes: int) -> tuple[int, int]:
    """(batch size, iterations) that spend ``episodes`` per pair the paper's way: both scale
    with the square root of the budget's share of the paper's (1024 x 2500 at the full
    budget), the batch kept within 16 .. 1024."""
    share = episodes / PAPER_EPISODES
    batch = int(min(1024, max(16, round(1024 * math.sqrt(share)))))
    return batch, max(1, episodes // batch)


@dataclasses.dataclass
class GradientMethod:
    """Pairs trained by gradients through the physics (`mjcomm.training.population.train`).

    Attributes:
        name: the method's name in tables.
        torque_curriculum: spend the first fifth of the iterations on the paper's torque
            curriculum (uniform intents, loss = Phi / Phi_unit, sender only).
        intent_curriculum: 'none', 'frequency' (intents enter training in order of
            frequency) or 'rarest_first' (in reverse order);
            `mjcomm.core.intents.curriculum_window`.
        overrides: further `Config` keys of the method's own (learning_rate, hidden_size, ...);
            a task's rule keys cannot be overridden.
    """

    name: str = "paper"
    torque_curriculum: bool = True
    intent_curriculum: str = "none"
    overrides: dict = dataclasses.field(default_factory=dict)

    def config(self, task: Task, n_pairs: int):
        """The training `Config` this method runs for ``task`` with ``n_pairs`` pairs."""
        from mjcomm.methods.api import RULE_KEYS, MethodError

        ruled = sorted(set(self.overrides) & set(RULE_KEYS))
        if ruled:
            raise MethodError(f"method {self.name!r}: {ruled} are the task's rules, not a method's")
        batch, iterations = budget_shape(task.episodes)
        # chunks of log_every iterations; curriculum and protocol both whole chunks
        log_every = max(1, min(50, iterations // 20))
        unit = 5 * log_every if self.torque_curriculum else log_every
        iterations = max(5 * log_every, iterations // (5 * log_every) * 5 * log_every)
        values = {}
        if self.overrides.get("intent_assignment", "learned") != "learned":
            # the assignment step ends a chunk: the multiple of log_every nearest the default
            default = {f.name: f.default for f in dataclasses.fields(Config)}["assignment_every"]
            every = self.overrides.get(
                "assignment_every", log_every * max(1, round(default / log_every))
            )
            values["assignment_every"] = every

            def spent(its: int) -> int:
                # the training's episodes and the assignment steps' rollouts, within the budget
                protocol = its - (its // 5 if self.torque_curriculum else 0)
                return its * batch + assignment.rollouts(protocol, every, task.n_intents)

            while iterations > unit and spent(iterations) > task.episodes:
                iterations -= unit
        curriculum = iterations // 5 if self.torque_curriculum else 0
        values.update(
            population_size=n_pairs,
            batch_size=batch,
            iterations=iterations - curriculum,
            curriculum_iterations=curriculum,
            intent_curriculum=self.intent_curriculum,
            log_every=log_every,
            checkpoint_every=0,
        )
        return from_dict({**values, **self.overrides}, base=task.config)

    def train(self, task: Task, keys: jax.Array) -> Agents:
        config = self.config(task, int(keys.shape[0]))
        game = G.make_game(task.game.arm, config)
        state = population.train(game, keys)
        params = state.params
        return Agents(params.sender, params.receiver, mlp_sender, receiver_logits)


register("paper")(lambda: GradientMethod("paper", torque_curriculum=True))
register("paper_nocurr")(lambda: GradientMethod("paper_nocurr", torque_curriculum=False))
register("frequency")(
    lambda: GradientMethod("frequency", torque_curriculum=False, intent_curriculum="frequency")
)
register("mirror")(
    lambda: GradientMethod(
        "mirror",
        torque_curriculum=False,
        intent_curriculum="frequency",
        overrides={"other_play": "mirror"},
    )
)
"""``frequency`` with other-play over the arm's mirror images (``other_play = 'mirror'``;
docs/grounding.md)."""
register("mirror_sorted")(
    lambda: GradientMethod(
        "mirror_sorted",
        torque_curriculum=False,
        intent_curriculum="frequency",
        overrides={"other_play": "mirror", "intent_assignment": "energy_sorted"},
    )
)
"""``mirror`` with each pair's messages sorted onto the intents by their energy (the cheapest
message to the most frequent intent) every ``assignment_every`` iterations
(``intent_assignment = 'energy_sorted'``; docs/grounding.md)."""
