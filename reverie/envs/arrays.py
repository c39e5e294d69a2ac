"""The numpy stepping protocol: one declared fast path beside TensorDict stepping.

A transform that repeats an action for many primitive steps (torchrl's ``FrameSkipTransform``,
Reverie's :class:`~reverie.transforms.primitives.RepeatUntilStateChange`) pays TensorDict's
checks and copies on every primitive, and on a rendering-free soccer env those cost more than
the physics. Where the base env and each transform between it and the repeater also step on
numpy arrays, the repeats run on arrays, and only the last primitive becomes a tensordict.

The protocol has two sides:

- :class:`ArrayStepEnv`: ``step_arrays(tensordict) -> dict`` takes one step, as ``_step``
  does, with the action read from ``tensordict``, and returns its outputs as numpy arrays under
  the keys ``_step`` writes; ``pack_arrays(arrays) -> TensorDict`` makes the tensordict of
  such a step. ``_step`` must be ``pack_arrays(step_arrays(td))``.
- :class:`ArrayStepTransform`: ``step_arrays(previous, arrays)`` writes, into a step's
  ``arrays``, what the transform's ``_step`` writes into a tensordict, with ``previous`` the
  arrays of the step before (for memories that carry on).

Both paths must give the same outputs, step for step;
``tests/transforms/test_primitives.py`` checks them against each other on long rollouts.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np
from tensordict import TensorDictBase

__all__ = ["ArrayStepEnv", "ArrayStepTransform"]


@runtime_checkable
class ArrayStepEnv(Protocol):
    """A base env that can take a step on numpy arrays (see the module docstring)."""

    def step_arrays(self, tensordict: TensorDictBase) -> dict[str, np.ndarray]:
        """One step's outputs as numpy arrays, the action read from ``tensordict``."""

    def pack_arrays(self, arrays: Mapping[str, np.ndarray]) -> TensorDictBase:
        """The tensordict of one step's arrays."""


@runtime_checkable
class ArrayStepTransform(Protocol):
    """A transform that can do its step on numpy arrays (see the module docstring)."""

    def step_arrays(
        self, previous: Mapping[str, np.ndarray], arrays: dict[str, np.ndarray]
    ) -> None:
        """Write into ``arrays`` what ``_step`` writes, ``previous`` being the last step's."""
