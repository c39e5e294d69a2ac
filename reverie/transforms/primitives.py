"""Actions built from action primitives, and the state partitions they are defined on.

Asada et al. call a run of one motor primitive, repeated until the visual state changes, an
*action*: it removes the "state-action deviation" where one forward step far from the goal
seldom leaves the state "goal far" and the transitions look random.

- :class:`RepeatUntilStateChange` is that action: it repeats the chosen primitive in the env
  until the discrete state changes, the episode ends or a cap is reached.
- :class:`MergeStates` relabels a fine discrete state into a coarser partition (for example the
  one built by :func:`reverie.algos.statespace.action_based_states`).
- :class:`PreviousAction` folds the action that led into a state into the state's index: a
  memory of one action, for a camera state that aliases how the robot got there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, OneHot
from torchrl.envs import Transform

from reverie._shim import complete_done
from reverie.envs.arrays import ArrayStepEnv, ArrayStepTransform

__all__ = ["RepeatUntilStateChange", "MergeStates", "PreviousAction"]


class RepeatUntilStateChange(Transform):
    """Repeat the action until a discrete state key changes, summing the rewards.

    Like torchrl's ``FrameSkipTransform`` it steps its parent again with the same action, from
    the latest observation so that memories kept in the tensordict carry on. The parent of a
    transform inside a ``Compose`` is the base env with the transforms *before* it (copies of
    them), so place this after the transform that writes the state (``DiscretizeState``,
    :class:`MergeStates`): each repeated primitive then goes through them and the change is
    seen on the state they compute. Stateful transforms that must see whole actions (a
    curriculum) go after it. A repeat calls the base env's and those transforms' ``_step``
    directly: the action was already inverted by the outer step, and this loop runs once per
    primitive, where torchrl's checks and copies cost more than the physics.

    It stops after the first primitive whose next state differs from the state the action was
    chosen in, on ``done``, or after ``max_repeats`` primitives. It writes the number of
    primitives taken under ``out_keys[0]`` (0 on reset), and ORs the bool ``any_keys`` (such as
    ``collision``) over the repeats so that no event of an inner primitive is lost.

    Where the base env and every transform before this one can step on numpy arrays (a
    ``step_arrays`` method, as :class:`~reverie.envs.soccer.SoccerShootEnv`,
    :class:`~reverie.transforms.vision.DiscretizeState` and :class:`MergeStates` have), the
    repeats run on arrays and only the last primitive's output becomes a tensordict: the same
    result, at a fraction of the cost per primitive. Otherwise each repeat goes through the
    tensordict ``_step`` of each.

    Only unbatched envs are supported: a batch of envs would need each to stop on its own.

    Args:
        in_keys: the discrete state keys to watch (default ``["discrete_state"]``); a change of
            any of them ends the action.
        out_keys: where the repeat count goes (default ``["repeats"]``).
        max_repeats: the cap on primitives per action.
        any_keys: bool keys of the next step to OR over the repeats.

    Example:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.transforms.vision import DiscretizeState
        >>> env = TransformedEnv(
        ...     make_env("soccer_shoot", render=False, seed=0),
        ...     Compose(DiscretizeState(), RepeatUntilStateChange(max_repeats=20)),
        ... )
        >>> td = env.rollout(5, break_when_any_done=False)  # random actions, 5 of them
        >>> td["next", "repeats"].shape
        torch.Size([5, 1])
    """

    def __init__(
        self,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        max_repeats: int = 50,
        any_keys: Sequence[NestedKey] = (),
    ):
        if max_repeats < 1:
            raise ValueError(f"max_repeats must be >= 1, got {max_repeats}.")
        in_keys = list(in_keys) if in_keys is not None else ["discrete_state"]
        out_keys = list(out_keys) if out_keys is not None else ["repeats"]
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.max_repeats = int(max_repeats)
        self.any_keys = list(any_keys)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        parent = self.parent
        if parent is None:
            raise RuntimeError("RepeatUntilStateChange must sit inside a TransformedEnv.")
        if parent.batch_size.numel() > 1:
            raise ValueError("RepeatUntilStateChange supports unbatched envs only.")
        reward_key, done_keys = parent.reward_key, parent.done_keys
        # torchrl's "done" entries are the OR of the others, so they alone say the episode ended
        ends = [k for k in done_keys if (k if isinstance(k, str) else k[-1]) == "done"]
        before = [tensordict.get(key) for key in self.in_keys]
        # copies, so that the sums below do not write into the first primitive's tensors
        reward = next_tensordict.get(reward_key).clone()
        flags = {key: next_tensordict.get(key).clone() for key in self.any_keys}
        repeats, current = 1, None
        arrays = self._array_path(parent)
        if (
            arrays is not None
            and self.max_repeats > 1
            and not self._stops(before, next_tensordict, ends)
        ):
            return self._repeat_arrays(tensordict, next_tensordict, arrays, before, ends)
        while repeats < self.max_repeats and not self._stops(before, next_tensordict, ends):
            if current is None:
                # the next primitive starts from the latest observation, so that transforms
                # with memory (DiscretizeState's last-seen positions) carry it through the
                # repeats; ``tensordict`` already went through the inverse transforms
                current = tensordict.copy()
                skip = {reward_key, *done_keys}
                carried = [k for k in next_tensordict.keys(True, True) if k not in skip]
                base, transforms = parent.base_env, parent.transform
                done_spec, complete = base.full_done_spec, None
            for key in carried:
                current.set(key, next_tensordict.get(key))
            # what the parent's ``_step`` does, without inverting the action a second time
            next_tensordict = base._step(current)
            if complete is None:  # an env's step output keeps its keys from step to step
                complete = all(k in next_tensordict.keys(True, True) for k in done_keys)
            if not complete:  # as TransformedEnv._step does for envs that leave some out
                next_tensordict = complete_done(base, done_spec, next_tensordict)
            next_tensordict = transforms._step(current, next_tensordict)
            reward.add_(next_tensordict.get(reward_key))
            for key, value in flags.items():
                value.logical_or_(next_tensordict.get(key))
            repeats += 1
        next_tensordict.set(reward_key, reward)
        for key, value in flags.items():
            next_tensordict.set(key, value)
        count = torch.full(
            (*parent.batch_size, 1), repeats, dtype=torch.int64, device=reward.device
        )
        return next_tensordict.set(self.out_keys[0], count)

    def _array_path(self, parent) -> list | None:
        """The base env and transforms of the numpy path, or ``None`` where one lacks it.

        The numpy path (:mod:`reverie.envs.arrays`) needs an
        :class:`~reverie.envs.arrays.ArrayStepEnv` base env (as
        :class:`~reverie.envs.soccer.SoccerShootEnv` is) and, before this transform, only
        :class:`~reverie.envs.arrays.ArrayStepTransform` transforms
        (:class:`~reverie.transforms.vision.DiscretizeState`, :class:`MergeStates`), all on
        string keys.
        """
        # looked up once per action, not per primitive: a few microseconds, so not cached
        base, transforms = parent.base_env, list(parent.transform)
        keys = [*self.in_keys, *self.any_keys, parent.reward_key, *parent.done_keys]
        ok = (
            (parent.device is None or parent.device.type == "cpu")
            and isinstance(base, ArrayStepEnv)
            and all(isinstance(t, ArrayStepTransform) for t in transforms)
            and all(isinstance(k, str) for k in keys)
        )
        return [base, transforms] if ok else None

    def _repeat_arrays(self, tensordict, next_tensordict, path, before, ends):
        """The repeats on numpy arrays: one tensordict at the end instead of one per primitive.

        The same steps as the tensordict loop of :meth:`_step`, without its per-primitive
        cost: only the last primitive's output becomes a tensordict, with the summed reward
        and the ORed flags.
        """
        base, transforms = path
        parent = self.parent
        reward_key = parent.reward_key
        previous = {k: v.numpy() for k, v in next_tensordict.items(True, True)}
        watched = [np.asarray(v.cpu()) for v in before]
        reward = float(previous[reward_key].sum())
        flags = {key: bool(previous[key].any()) for key in self.any_keys}
        repeats = 1
        while repeats < self.max_repeats:
            arrays = base.step_arrays(tensordict)
            for t in transforms:
                t.step_arrays(previous, arrays)
            reward += float(arrays[reward_key].sum())
            for key in flags:
                flags[key] = flags[key] or bool(arrays[key].any())
            repeats += 1
            previous = arrays
            if any(arrays[k].any() for k in ends if k in arrays) or any(
                (arrays[k] != v).any() for k, v in zip(self.in_keys, watched)
            ):
                break
        out = base.pack_arrays(previous)
        out.set(reward_key, torch.full_like(out.get(reward_key), reward))
        for key, value in flags.items():
            out.set(key, torch.full_like(out.get(key), value))
        count = torch.full((*parent.batch_size, 1), repeats, dtype=torch.int64)
        return out.set(self.out_keys[0], count)

    def _stops(self, before: list[torch.Tensor], next_tensordict: TensorDictBase, ends):
        """Whether the action ends here: an episode end or a change of a watched state."""
        for key in ends:
            value = next_tensordict.get(key, None)
            if value is not None and value.any():
                return True
        return any(
            (next_tensordict.get(key) != value).any() for key, value in zip(self.in_keys, before)
        )

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        zeros = torch.zeros(
            (*tensordict_reset.batch_size, 1), dtype=torch.int64, device=tensordict_reset.device
        )
        return tensordict_reset.set(self.out_keys[0], zeros)

    def transform_observation_spec(self, observation_spec):
        """Add the repeat count, an int64 in ``[0, max_repeats]``."""
        observation_spec[self.out_keys[0]] = Bounded(
            low=0,
            high=self.max_repeats,
            shape=(*observation_spec.shape, 1),
            dtype=torch.int64,
            device=observation_spec.device,
        )
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Not available: the transform steps an env, so it only works inside one."""
        raise RuntimeError("RepeatUntilStateChange only works appended to a TransformedEnv.")


class MergeStates(Transform):
    """Relabel a discrete state through a table: ``state <- mapping[state]``.

    Use it to run a learner on a coarser partition of a fine state (an action-based state
    space), before :class:`RepeatUntilStateChange` so that an action lasts until the *merged*
    state changes. It works in an env, in a ``Compose`` and on replay samples.

    Args:
        mapping: the new state of each old state (int, values in ``[0, num_states)``).
        in_keys: the fine state (default ``["discrete_state"]``).
        out_keys: the merged state (default: the same key, overwritten).

    Example:
        >>> from tensordict import TensorDict
        >>> t = MergeStates(torch.tensor([0, 0, 1]))
        >>> t(TensorDict({"discrete_state": torch.tensor([[2]])}, [1]))["discrete_state"]
        tensor([[1]])
    """

    def __init__(
        self,
        mapping: torch.Tensor,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        in_keys = list(in_keys) if in_keys is not None else ["discrete_state"]
        out_keys = list(out_keys) if out_keys is not None else list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        mapping = torch.as_tensor(mapping).long()
        if mapping.ndim != 1 or int(mapping.min()) < 0:
            raise ValueError("mapping must be a 1-D table of non-negative state indices.")
        self.register_buffer("mapping", mapping)
        self.num_states = int(mapping.max()) + 1

    def _apply_transform(self, state: torch.Tensor) -> torch.Tensor:
        return self.mapping[state.long()]

    def step_arrays(self, previous: Mapping[str, np.ndarray], arrays: dict[str, np.ndarray]):
        """What a step does, on numpy arrays (the numpy path of :class:`RepeatUntilStateChange`).

        Args:
            previous: the last step's arrays (unused: the mapping has no memory).
            arrays: the step's arrays; the merged states go in under ``out_keys``.
        """
        mapping = self.mapping.cpu().numpy()  # a view, for a table on the CPU
        for key_in, key_out in zip(self.in_keys, self.out_keys):
            arrays[key_out] = np.asarray(mapping[arrays[key_in]])

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        """The merged state: an int64 in ``[0, num_states)`` of the fine state's shape."""
        for key_in, key_out in zip(self.in_keys, self.out_keys):
            spec = observation_spec[key_in]
            observation_spec[key_out] = Bounded(
                low=0,
                high=self.num_states - 1,
                shape=spec.shape,
                dtype=torch.int64,
                device=spec.device,
            )
        return observation_spec


class PreviousAction(Transform):
    """Fold the action that led into each state into a discrete state: ``state * kinds + kind``.

    A camera state pools scenes that differ in how the robot reached them (a spin that brings
    the ball to the centre, or a push), and a value learner that takes it for Markov pools
    their values too. This transform gives the state a memory of one action: ``kind`` is
    ``groups[a] + 1`` for the action ``a`` whose step led to the state, and 0 after a reset.
    Append it after :class:`RepeatUntilStateChange`, so that ``a`` is a whole action; its
    inverse hands the plain state back to the transforms before it, so the repeats still end
    when the plain state changes.

    The action is read from ``action_key``: one-hot (the last dimension) where the env's action
    spec is ``OneHot`` (outside an env: where it is a bool tensor), else an index.

    Args:
        num_actions: the number of actions.
        groups: the memory's class of each action (values ``0 .. g - 1``); default: each
            action its own. ``kinds`` is then ``g + 1``.
        in_keys: the discrete state (default ``["discrete_state"]``), overwritten.
        action_key: the action entry.

    Example:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.transforms.vision import DiscretizeState
        >>> env = TransformedEnv(
        ...     make_env("soccer_shoot", render=False, seed=0),
        ...     Compose(DiscretizeState(), RepeatUntilStateChange(), PreviousAction(9)),
        ... )
        >>> env.observation_spec["discrete_state"].space.n  # 319 camera states x (9 + 1)
        3190
        >>> int(env.reset()["discrete_state"]) % 10  # no action yet
        0
    """

    def __init__(
        self,
        num_actions: int,
        *,
        groups: Sequence[int] | None = None,
        in_keys: Sequence[NestedKey] | None = None,
        action_key: NestedKey = "action",
    ):
        if int(num_actions) < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions!r}.")
        groups = list(range(int(num_actions))) if groups is None else [int(g) for g in groups]
        if len(groups) != int(num_actions) or min(groups) < 0:
            raise ValueError(
                f"groups must give each of the {num_actions} actions a class >= 0, got {groups}."
            )
        in_keys = list(in_keys) if in_keys is not None else ["discrete_state"]
        super().__init__(in_keys=in_keys, out_keys=list(in_keys))
        self.action_key = action_key
        self.register_buffer("kind", torch.tensor(groups, dtype=torch.int64) + 1)
        self.kinds = int(self.kind.max()) + 1
        self._spec_one_hot: bool | None = None

    def _kind_of(self, action: torch.Tensor) -> torch.Tensor:
        if self._one_hot(action):
            action = action.long().argmax(-1)
        return self.kind[action.long()]

    def _one_hot(self, action: torch.Tensor) -> bool:
        """Whether ``action`` is one-hot: by the env's action spec, else a bool tensor is."""
        if self._spec_one_hot is None:
            parent = self.parent  # looked up once: a transform's parent is rebuilt per call
            if parent is None or self.action_key not in parent.full_action_spec.keys(True):
                return action.dtype == torch.bool
            self._spec_one_hot = isinstance(parent.full_action_spec[self.action_key], OneHot)
        return self._spec_one_hot

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        kind = self._kind_of(tensordict.get(self.action_key))
        for key in self.in_keys:
            state = next_tensordict.get(key)
            next_tensordict.set(key, state * self.kinds + kind.reshape(state.shape))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        for key in self.in_keys:
            tensordict_reset.set(key, tensordict_reset.get(key) * self.kinds)
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # the transforms before this one (the repeats' state comparison) see the plain state
        for key in self.in_keys:
            if key in tensordict.keys(True):
                tensordict.set(key, tensordict.get(key) // self.kinds)
        return tensordict

    def transform_observation_spec(self, observation_spec):
        """The state has ``kinds`` times the states."""
        for key in self.in_keys:
            old = observation_spec[key]
            n = getattr(old.space, "n", None)  # a Categorical's, else a Bounded's high + 1
            n = int(old.space.high.max()) + 1 if n is None else int(n)
            observation_spec[key] = Categorical(
                n * self.kinds, shape=old.shape, dtype=torch.int64, device=old.device
            )
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Not available: the memory needs the env's steps, so it only works inside one."""
        raise RuntimeError("PreviousAction only works appended to a TransformedEnv.")
