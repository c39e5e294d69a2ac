"""A behaviour that hands each trial over from a learner to an expert after a random roll-in."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["Handover"]


class Handover(TensorDictModuleBase):
    """The learner acts for the first ``k`` actions of a trial, then the expert finishes it.

    At each trial's first step (``step_count`` 0, as torchrl's ``StepCounter`` writes it)
    ``k`` is drawn: with probability ``share`` uniformly from ``0 .. max_roll_in``, otherwise
    never (the learner plays the whole trial). This is the roll-in/roll-out scheme of
    AggreVaTe (Ross and Bagnell, 2014): an off-policy learner sees, from the states its own
    behaviour reaches, what the expert would make of them; it learns from every step, the
    expert's included. ``learner`` always runs (its keys stay in the output); where the expert
    has taken over, its ``action`` replaces the learner's, and ``handover`` says so.

    Args:
        learner: the learner's exploration policy.
        expert: a policy writing ``action`` (e.g. a true-state controller).
        share: the share of trials handed over, in [0, 1].
        max_roll_in: the most learner actions before a handover.
        seed: seeds the draws.
        step_key: the key of the trial's action count.
        action_key: the key both policies write.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> learner = TensorDictModule(lambda s: torch.zeros_like(s), ["step_count"], ["action"])
        >>> expert = TensorDictModule(lambda s: torch.ones_like(s), ["step_count"], ["action"])
        >>> policy = Handover(learner, expert, share=1.0, max_roll_in=0, seed=0)
        >>> policy(TensorDict(step_count=torch.tensor([0])))["action"]  # handed over at once
        tensor([1])
    """

    def __init__(
        self,
        learner: TensorDictModuleBase,
        expert: torch.nn.Module,
        *,
        share: float,
        max_roll_in: int,
        seed: int,
        step_key: NestedKey = "step_count",
        action_key: NestedKey = "action",
    ):
        super().__init__()
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share must lie in [0, 1], got {share}.")
        if max_roll_in < 0:
            raise ValueError(f"max_roll_in must be >= 0, got {max_roll_in}.")
        self.learner, self.expert = learner, expert
        self.share, self.max_roll_in = float(share), int(max_roll_in)
        self.step_key, self.action_key = step_key, action_key
        self.in_keys = [*learner.in_keys, step_key]
        self.out_keys = [*learner.out_keys, "handover"]
        self.generator = torch.Generator().manual_seed(int(seed))
        self.handover_at: torch.Tensor | None = None  # per env: the action the expert takes over

    def _draw(self, shape: torch.Size) -> torch.Tensor:
        handed = torch.rand(shape, generator=self.generator) < self.share
        roll_in = torch.randint(0, self.max_roll_in + 1, shape, generator=self.generator)
        return torch.where(handed, roll_in.double(), torch.full(shape, math.inf, dtype=float))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Act: the learner's action, or the expert's once this trial's roll-in is over."""
        step = tensordict.get(self.step_key).reshape(tensordict.shape)
        new = step == 0
        if self.handover_at is None or self.handover_at.shape != step.shape:
            # the first call (or a new batch shape): one draw serves every row, new or not
            self.handover_at, new = self._draw(step.shape), torch.zeros_like(new)
        if new.any():
            self.handover_at = torch.where(new, self._draw(step.shape), self.handover_at)
        tensordict = self.learner(tensordict)
        expert = step.double() >= self.handover_at
        if expert.any():
            expert_action = self.expert(tensordict.clone(False)).get(self.action_key)
            shaped = expert.reshape(*expert.shape, *([1] * (expert_action.ndim - expert.ndim)))
            action = torch.where(shaped, expert_action, tensordict.get(self.action_key))
            tensordict.set(self.action_key, action)
        return tensordict.set("handover", expert.reshape(*tensordict.shape, 1))
