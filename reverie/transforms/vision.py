"""Colour-blob vision for the soccer task: image features from pixels, and a Q-table state.

The soccer env (:class:`reverie.envs.soccer.SoccerShootEnv`) paints every object in one flat
colour, as the coloured balls and goals of Asada et al.'s robot soccer experiments were painted
for their colour-tracking hardware. Two transforms turn its camera image into the discrete state
of their Q-learner:

- :class:`ColorBlobs` segments the ball, the goal (its back panel and two posts) and the
  goalkeeper by colour and writes their blob features, laid out as :data:`BLOB_FIELDS`;
- :class:`DiscretizeState` maps those features to one state index: position
  (left / centre / right) and size (small / medium / large) of each object, the goal's
  orientation, and "lost" (and optionally "occluded") states for objects out of sight.

The env computes the same ``blobs`` without any pixels by projecting the objects' shapes through
its camera, so that a learner can run rendering-free and switch to pixels unchanged.

Blob layout (:data:`BLOB_FIELDS`), for each object ``o`` in ``ball``, ``goal``, ``keeper``:

- ``o_present``: 1.0 when at least ``min_pixels`` pixels show the object, else 0.0;
- ``o_x``, ``o_y``: the centroid of those pixels, normalised to [-1, 1] (left/top is -1);
- ``o_size``: the height of their bounding box as a fraction of the image height;
- ``o_width``: the width of their bounding box as a fraction of the image width;

and, after the goal's entries, ``goal_orientation`` in [-1, 1]: ``(h_r - h_l) / (h_r + h_l)``
from the apparent heights of the right and left posts. The nearer post looks taller, so it is
negative when the robot stands nearer the left post (to the left of the goal's axis), positive
nearer the right one, and 0 head-on or when no post is in view. With one post in view (the goal
cut by the image's edge) it reads -1 or +1, which says which post is in view rather than how the
goal is turned; the last entry, ``goal_shape``, is the same ratio taken only while both posts
are in view (the goal's whole trapezoid, the paper's orientation cue), else 0. Every entry of an
object that is not in view is 0.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs import ObservationTransform, Transform

# the soccer env's palette and blob layout, re-exported: they sit with the env
from reverie.envs.soccer_blobs import (
    BLOB_FIELDS,
    BLOB_INDEX,
    BLOB_OBJECTS,
    COLOR_CLASSES,
    SOCCER_COLORS,
    blob_spec,
)

__all__ = [
    "BLOB_OBJECTS",
    "BLOB_FIELDS",
    "BLOB_INDEX",
    "COLOR_CLASSES",
    "SOCCER_COLORS",
    "blob_features",
    "blob_spec",
    "ALIGNMENT",
    "DEFAULT_FOV",
    "DEFAULT_POSITION_DEGREES",
    "DEFAULT_SIZE_BOUNDS",
    "DEFAULT_SIZE_DEGREES",
    "ColorBlobs",
    "DiscretizeState",
]


def _numpy(value: torch.Tensor | None) -> np.ndarray | None:
    return None if value is None else value.detach().cpu().numpy()


def _extent(counts: torch.Tensor) -> torch.Tensor:
    """Length of the span from the first to the last non-zero entry on the last dim (0: none)."""
    n = counts.shape[-1]
    at = torch.arange(n, device=counts.device)
    seen = counts > 0
    first = torch.where(seen, at, n).amin(-1)
    last = torch.where(seen, at, -1).amax(-1)
    return (last - first + 1).clamp_min(0)


def blob_features(
    row_counts: torch.Tensor, col_counts: torch.Tensor, min_pixels: int = 1
) -> torch.Tensor:
    """Blob features laid out as :data:`BLOB_FIELDS` from per-class pixel counts.

    Args:
        row_counts: ``(..., 5, H)`` pixels of each class of :data:`COLOR_CLASSES` in each row.
        col_counts: ``(..., 5, W)`` pixels of each class in each column.
        min_pixels: fewest pixels for an object to count as present.

    Returns:
        float32 ``(..., len(BLOB_FIELDS))``.
    """
    height, width = row_counts.shape[-1], col_counts.shape[-1]
    device = row_counts.device
    # per object (ball, goal, keeper, then the two posts alone): pixels per row and column
    row_counts, col_counts = row_counts.float(), col_counts.float()
    goal_rows = row_counts[..., 1:4, :].sum(-2, keepdim=True)
    rows = [row_counts[..., :1, :], goal_rows, row_counts[..., 4:, :], row_counts[..., 2:4, :]]
    rows = torch.cat(rows, -2)
    goal_cols = col_counts[..., 1:4, :].sum(-2, keepdim=True)
    cols = torch.cat([col_counts[..., :1, :], goal_cols, col_counts[..., 4:, :]], -2)
    row_at = (torch.arange(height, device=device) + 0.5) / height * 2 - 1
    col_at = (torch.arange(width, device=device) + 0.5) / width * 2 - 1
    n = rows[..., :3, :].sum(-1)
    present = n >= min_pixels
    safe = n.clamp_min(1)
    heights = _extent(rows)  # (..., 5)
    per_object = torch.stack(
        [
            present.float(),
            (cols * col_at).sum(-1) / safe,
            (rows[..., :3, :] * row_at).sum(-1) / safe,
            heights[..., :3] / height,
            _extent(cols) / width,
        ],
        -1,
    )
    per_object = torch.where(present.unsqueeze(-1), per_object, 0.0)
    left, right = heights[..., 3].float(), heights[..., 4].float()
    both = left + right
    ratio = (right - left) / both.clamp_min(1)
    orientation = torch.where((both > 0) & present[..., 1], ratio, 0.0).unsqueeze(-1)
    shape = torch.where((left > 0) & (right > 0) & present[..., 1], ratio, 0.0).unsqueeze(-1)
    ball, goal, keeper = per_object.unbind(-2)
    return torch.cat([ball, goal, orientation, keeper, shape], -1)


class ColorBlobs(ObservationTransform):
    """Find the ball, the goal and the goalkeeper in ``pixels`` by colour; write ``blobs``.

    A pixel belongs to a class when every channel is within ``tolerance`` of one of the class's
    colours. The goal blob is its panel and both posts; the posts are also measured on their own
    for the goal's orientation. The features are laid out as :data:`BLOB_FIELDS`. Works on any
    batch of uint8 ``(..., H, W, 3)`` images; the input image is kept.

    Args:
        in_keys: the image(s) to segment.
        out_keys: where the blob vector(s) go.
        colors: RGB colour(s) of each class of :data:`COLOR_CLASSES`, either one ``(r, g, b)``
            or a list of them; missing classes take :data:`SOCCER_COLORS`.
        tolerance: largest per-channel difference (0-255) for a pixel to match a colour.
        min_pixels: fewest pixels for an object to count as present.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from reverie.envs import SoccerShootEnv
        >>> from reverie.transforms import BLOB_INDEX, ColorBlobs
        >>> env = SoccerShootEnv(mission=0.0, seed=0)  # the ball right in front
        >>> env = TransformedEnv(env, ColorBlobs(out_keys=["pixel_blobs"]))
        >>> td = env.reset()
        >>> td["pixel_blobs"][BLOB_INDEX["ball_present"]]
        tensor(1.)
    """

    def __init__(
        self,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        colors: Mapping[str, Sequence] | None = None,
        tolerance: int = 40,
        min_pixels: int = 1,
    ):
        in_keys = ["pixels"] if in_keys is None else list(in_keys)
        out_keys = ["blobs"] if out_keys is None else list(out_keys)
        if len(in_keys) != len(out_keys):
            raise ValueError(f"ColorBlobs needs one out_key per in_key, got {in_keys}, {out_keys}.")
        colors = dict(colors or {})
        unknown = sorted(set(colors) - set(COLOR_CLASSES))
        if unknown:
            raise ValueError(f"Unknown colour class(es) {unknown}; allowed: {list(COLOR_CLASSES)}.")
        if not 0 <= tolerance <= 255:
            raise ValueError(f"tolerance must be in [0, 255], got {tolerance}.")
        if min_pixels < 1:
            raise ValueError(f"min_pixels must be >= 1, got {min_pixels}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        palette, owner = [], []
        for k, name in enumerate(COLOR_CLASSES):
            shades = torch.as_tensor(colors.get(name, SOCCER_COLORS[name]), dtype=torch.int64)
            shades = shades.reshape(-1, 3)
            palette.append(shades)
            owner += [k] * len(shades)
        palette = torch.cat(palette)
        if len(palette) > 63:
            raise ValueError(f"ColorBlobs takes at most 63 colours, got {len(palette)}.")
        bits = 1 << torch.arange(len(palette))
        # channel_bits[c, v]: the colours whose channel c is within tolerance of the value v,
        # as a bit set, so that three lookups and two ands match a pixel against every colour
        values = torch.arange(256)
        near = (values[None, :, None] - palette.T[:, None, :]).abs() <= tolerance  # (3, 256, C)
        self.register_buffer("channel_bits", (near * bits).sum(-1))
        owner = torch.tensor(owner)
        self.register_buffer(
            "class_bits",
            torch.stack([(bits * (owner == k)).sum() for k in range(len(COLOR_CLASSES))]),
        )
        self.register_buffer("_channel_offsets", torch.tensor([0, 256, 512]))
        self.register_buffer("palette", palette.to(torch.uint8))
        self.tolerance, self.min_pixels = int(tolerance), int(min_pixels)

    def class_masks(self, pixels: torch.Tensor) -> torch.Tensor:
        """Boolean masks ``(..., 5, H, W)`` of the pixels of each class of :data:`COLOR_CLASSES`."""
        # index_select rather than advanced indexing: the latter spreads even a small image
        # over threads, which on a busy machine costs a hundred times more than it saves
        index = (pixels.long() + self._channel_offsets).flatten()
        match = self.channel_bits.flatten().index_select(0, index).view(pixels.shape)
        match = match[..., 0] & match[..., 1] & match[..., 2]
        return (match.unsqueeze(-3) & self.class_bits[:, None, None]) != 0

    def _apply_transform(self, pixels: torch.Tensor) -> torch.Tensor:
        masks = self.class_masks(pixels)
        return blob_features(masks.sum(-1), masks.sum(-2), self.min_pixels)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Add a ``blobs`` entry (float32, :data:`BLOB_FIELDS`) for each segmented image."""
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            image = observation_spec[in_key]
            batch = image.shape[:-3]
            observation_spec[out_key] = blob_spec(batch, image.device)
        return observation_spec


_POSITIONS = ("left", "centre", "right")
_POSITIONS5 = ("far left", "left", "centre", "right", "far right")
_SIZES = ("small", "medium", "large")
_ORIENTATIONS = ("left", "front", "right")
_LOST = {"side": (("lost", "left"), ("lost", "right")), "single": (("lost",),)}
_ORIENTATION_FIELDS = {"posts": "goal_orientation", "shape": "goal_shape"}
#: The pseudo-object of :class:`DiscretizeState` for the goal's bearing minus the ball's.
ALIGNMENT = "alignment"
#: Default small/medium and medium/large boundaries of each object's ``size`` (height fraction).
DEFAULT_SIZE_BOUNDS: dict[str, tuple[float, float]] = {
    "ball": (0.15, 0.30),  # about 1.6 m and 0.8 m away in the soccer env
    "goal": (0.22, 0.34),  # about 2.2 m and 1.4 m
    "keeper": (0.20, 0.35),  # about 1.8 m and 1.0 m
}
#: The soccer env's default camera, ``(horizontal, vertical)`` field of view in degrees (64x48).
DEFAULT_FOV: tuple[float, float] = (
    math.degrees(2 * math.atan(math.tan(math.radians(22.5)) * 4 / 3)),
    45.0,
)


def _degrees_of_x(x: float, fov: tuple[float, float]) -> float:
    return math.degrees(math.atan(x * math.tan(math.radians(fov[0]) / 2)))


def _degrees_of_size(size: float, fov: tuple[float, float]) -> float:
    return math.degrees(2 * math.atan(size * math.tan(math.radians(fov[1]) / 2)))


#: The default bins in degrees: today's bins on :data:`DEFAULT_FOV`, for ``fov=`` designs.
DEFAULT_POSITION_DEGREES: tuple[float, float] = (
    _degrees_of_x(-1 / 3, DEFAULT_FOV),
    _degrees_of_x(1 / 3, DEFAULT_FOV),
)
DEFAULT_SIZE_DEGREES: dict[str, tuple[float, float]] = {
    name: tuple(_degrees_of_size(b, DEFAULT_FOV) for b in bounds)
    for name, bounds in DEFAULT_SIZE_BOUNDS.items()
}


def _bin_names(kind: str, n: int) -> tuple[str, ...]:
    named = {("position", 3): _POSITIONS, ("position", 5): _POSITIONS5, ("size", 3): _SIZES}
    named[("orientation", 3)] = _ORIENTATIONS
    return named.get((kind, n), tuple(f"{kind} {i}" for i in range(n)))


def _increasing(label: str, bounds) -> tuple[float, ...]:
    try:
        values = tuple(float(b) for b in bounds)
    except (TypeError, ValueError):
        values = ()
    if not values or any(not a < b for a, b in zip(values, values[1:])):
        raise ValueError(f"{label} must be one or more increasing numbers, got {bounds!r}.")
    return values


class DiscretizeState(Transform):
    """Map blob features to one discrete state index, Asada et al.'s hand-designed state space.

    Each object of ``objects`` has sub-states: when in view, its position (left / centre /
    right, by its centroid's ``x``) and size (small / medium / large), and for the goal its
    orientation (left / front / right: which post looks nearer); when out of view, "lost",
    either one state (``lost="single"``) or two (``lost="side"``: lost on the left or the right,
    from where the object was last seen; one not seen yet in the episode counts as right).
    With ``occluded=True`` the ball has one more sub-state, "occluded": out of view, while the
    keeper is in view and covers the column where the ball was last seen.

    With ``objects=("ball", "goal")`` that is the 3^5 = 243 states of the paper while both are
    in view, and 319 states in all with ``lost="side"``. Indices ``0 .. 242`` are the in-view
    grid, in the order (ball position, ball size, goal position, goal size, goal orientation);
    the states with an object out of view follow. :meth:`decode` names the sub-states of an
    index and :meth:`encode` is its inverse.

    The grid can be refined without changing that structure:

    - any number of increasing boundaries per sub-state (``position_bounds`` and
      ``size_bounds`` per object, ``orientation_bounds``): ``n`` boundaries make ``n + 1``
      bins, named as above for 3 (and 5 positions: far left ... far right), else
      ``"position 0"``, ``"position 1"``, ...;
    - ``fov``: the camera's ``(horizontal, vertical)`` field of view in degrees. Then the
      bounds are angles, not image fractions: positions in degrees of bearing (negative on the
      left), sizes in degrees of apparent height (the image height, divided by the secant of
      the object's bearing, which a perspective lens stretches it by off its axis), and the
      alignment below in degrees; the same state design then means the same on any lens;
    - ``orientation="shape"`` reads the goal's orientation from ``goal_shape`` (both posts in
      view, see :data:`BLOB_FIELDS`) instead of ``goal_orientation``;
    - ``"alignment"`` in ``objects`` (with the ball and the goal): the goal's bearing minus the
      ball's, binned by ``alignment_bounds``, while both are in view. It says on which side of
      the ball-goal line the robot stands and how far off it (0 on the line, behind the ball),
      which the two objects' positions in coarse bins cannot. Out of view, it is "lost" on the
      side (``lost="side"``: negative last seen is "left") where it was last seen, so that the
      side of the line survives the goal or the ball leaving the image.

    ``lost="side"``, ``occluded`` and the alignment need memory: the last ``x`` at which each
    object was seen, and the last alignment (as half the difference of the two ``x``, whose
    sign is that of the bearing difference). It is kept in the tensordict under ``memory_key``
    (an observation entry, carried from step to step like any other) and set afresh at every
    reset. Applied outside an env (to replay samples), the transform reads the memory stored
    with the sample, or starts from none.

    Args:
        objects: which objects make the state, a subset of ``("ball", "goal", "keeper",
            "alignment")`` in any order (the order of the mixed-radix index).
        in_keys: the blob vector (one key).
        out_keys: the state index (one key); an int64 scalar per batch element.
        position_bounds: increasing boundaries of ``x`` (or of the bearing in degrees with
            ``fov``), for every object, or a mapping from object name to them.
        size_bounds: increasing boundaries of each object's ``size`` (degrees with ``fov``);
            objects left out use :data:`DEFAULT_SIZE_BOUNDS` (:data:`DEFAULT_SIZE_DEGREES`).
        orientation_bounds: increasing boundaries of the goal's orientation ratio.
        orientation: ``"posts"`` (``goal_orientation``) or ``"shape"`` (``goal_shape``).
        alignment_bounds: increasing boundaries of the goal's bearing minus the ball's (half
            the difference of their ``x`` without ``fov``).
        fov: ``(horizontal, vertical)`` field of view in degrees, or ``None`` for bounds in
            image units.
        lost: ``"side"`` or ``"single"``.
        occluded: add the ball's "occluded" sub-state (needs ``"ball"`` in ``objects``).
        memory_key: where the last-seen positions go; defaults to ``"<out_key>_last_x"``.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from reverie.envs import SoccerShootEnv
        >>> from reverie.transforms import DiscretizeState
        >>> env = SoccerShootEnv(render=False, mission=0.0, seed=0)
        >>> env = TransformedEnv(env, DiscretizeState())
        >>> td = env.rollout(5)
        >>> td["next", "discrete_state"].shape, env.transform.num_states
        (torch.Size([5]), 319)
        >>> env.transform.decode(0)
        {'ball': ('left', 'small'), 'goal': ('left', 'small', 'left')}
        >>> wide = DiscretizeState(  # a 120-degree lens, bins in degrees, and the alignment
        ...     objects=("ball", "goal", "alignment"), fov=(120.0, 100.0),
        ...     position_bounds=(-10.0, 10.0), alignment_bounds=(-20.0, -4.0, 4.0, 20.0),
        ... )
        >>> wide.num_states
        2233
    """

    def __init__(
        self,
        *,
        objects: Sequence[str] = ("ball", "goal"),
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        position_bounds: Sequence[float] | Mapping[str, Sequence[float]] | None = None,
        size_bounds: Mapping[str, Sequence[float]] | None = None,
        orientation_bounds: Sequence[float] = (-0.1, 0.1),
        orientation: str = "posts",
        alignment_bounds: Sequence[float] = (-0.05, 0.05),
        fov: Sequence[float] | None = None,
        lost: str = "side",
        occluded: bool = False,
        memory_key: NestedKey | None = None,
    ):
        objects = tuple(objects)
        allowed = (*BLOB_OBJECTS, ALIGNMENT)
        if not objects or len(set(objects)) != len(objects) or set(objects) - set(allowed):
            raise ValueError(f"objects must be distinct names from {allowed}, got {objects!r}.")
        if ALIGNMENT in objects and not {"ball", "goal"} <= set(objects):
            raise ValueError(f"'alignment' needs 'ball' and 'goal' in objects, got {objects!r}.")
        if lost not in _LOST:
            raise ValueError(f"lost must be one of {tuple(_LOST)}, got {lost!r}.")
        if orientation not in _ORIENTATION_FIELDS:
            raise ValueError(
                f"orientation must be one of {tuple(_ORIENTATION_FIELDS)}, got {orientation!r}."
            )
        if occluded and "ball" not in objects:
            raise ValueError("occluded=True is a ball sub-state; add 'ball' to objects.")
        if fov is not None:
            try:
                fov = tuple(float(f) for f in fov)
            except (TypeError, ValueError):
                fov = ()
            if len(fov) != 2 or not all(0 < f < 180 for f in fov):
                raise ValueError(
                    f"fov must be (horizontal, vertical) degrees, each in (0, 180), got {fov!r}."
                )
        default_sizes = DEFAULT_SIZE_BOUNDS if fov is None else DEFAULT_SIZE_DEGREES
        sizes = dict(default_sizes)
        for name, bounds in dict(size_bounds or {}).items():
            if name not in BLOB_OBJECTS:
                raise ValueError(
                    f"size_bounds has unknown object {name!r}; allowed {BLOB_OBJECTS}."
                )
            sizes[name] = bounds
        if position_bounds is None:
            position_bounds = (-1 / 3, 1 / 3) if fov is None else DEFAULT_POSITION_DEGREES
        if isinstance(position_bounds, Mapping):
            unknown = sorted(set(position_bounds) - set(BLOB_OBJECTS))
            if unknown:
                raise ValueError(f"position_bounds has unknown object(s) {unknown}.")
            default = (-1 / 3, 1 / 3) if fov is None else DEFAULT_POSITION_DEGREES
            positions = {o: position_bounds.get(o, default) for o in BLOB_OBJECTS}
        else:
            positions = {o: position_bounds for o in BLOB_OBJECTS}
        positions = {o: _increasing(f"position_bounds[{o!r}]", b) for o, b in positions.items()}
        sizes = {o: _increasing(f"size_bounds[{o!r}]", b) for o, b in sizes.items()}
        orientation_bounds = _increasing("orientation_bounds", orientation_bounds)
        alignment_bounds = _increasing("alignment_bounds", alignment_bounds)
        if fov is not None:
            for o, b in positions.items():
                if not all(abs(v) < fov[0] / 2 for v in b):
                    raise ValueError(
                        f"position_bounds[{o!r}] {b} must lie inside the lens's +-{fov[0] / 2}."
                    )
            # the comparisons run in image units: convert the angles once
            half_w, half_h = (math.tan(math.radians(f) / 2) for f in fov)
            positions = {
                o: tuple(math.tan(math.radians(v)) / half_w for v in b)
                for o, b in positions.items()
            }
            sizes = {
                o: tuple(math.tan(math.radians(v) / 2) / half_h for v in b)
                for o, b in sizes.items()
            }
        in_keys = ["blobs"] if in_keys is None else list(in_keys)
        out_keys = ["discrete_state"] if out_keys is None else list(out_keys)
        if len(in_keys) != 1 or len(out_keys) != 1:
            raise ValueError(f"DiscretizeState takes one in_key and one out_key, got {in_keys}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.objects, self.lost, self.occluded = objects, lost, bool(occluded)
        self.orientation, self.fov = orientation, None if fov is None else tuple(fov)
        self.needs_memory = lost == "side" or self.occluded or ALIGNMENT in objects
        if memory_key is None:
            out = out_keys[0]
            memory_key = (*out[:-1], f"{out[-1]}_last_x") if isinstance(out, tuple) else None
            memory_key = memory_key or f"{out}_last_x"
        self.memory_key = memory_key
        # the bounds, per sub-state digit, in image units
        bins = {}
        for o in BLOB_OBJECTS:
            bins[f"_position_{o}"] = positions[o]
            bins[f"_size_{o}"] = sizes[o]
        bins["orientation_bounds"] = orientation_bounds
        bins["alignment_bounds"] = alignment_bounds
        # per-object sub-state names, in-view ones first; dims: the names of each in-view digit
        self.dims: dict[str, tuple[tuple[str, ...], ...]] = {}
        self.substates: dict[str, tuple[tuple[str, ...], ...]] = {}
        self._visible: dict[str, int] = {}
        for name in objects:
            if name == ALIGNMENT:
                dims = [_bin_names("alignment", len(alignment_bounds) + 1)]
            else:
                dims = [
                    _bin_names("position", len(positions[name]) + 1),
                    _bin_names("size", len(sizes[name]) + 1),
                ]
                if name == "goal":
                    dims.append(_bin_names("orientation", len(orientation_bounds) + 1))
            self.dims[name] = tuple(dims)
            seen = tuple(itertools.product(*dims))
            hidden = _LOST[lost] + ((("occluded",),) if name == "ball" and self.occluded else ())
            self.substates[name] = seen + hidden
            self._visible[name] = len(seen)
        radix = [len(self.substates[o]) for o in objects]
        combos = list(itertools.product(*(range(n) for n in radix)))
        # the all-in-view grid first, each part in lexicographic order
        limits = [self._visible[o] for o in objects]
        in_view = [all(s < v for s, v in zip(c, limits)) for c in combos]
        self._combos = [c for c, v in zip(combos, in_view) if v]
        self._combos += [c for c, v in zip(combos, in_view) if not v]
        strides = [math.prod(radix[i + 1 :]) for i in range(len(radix))]
        lookup = [0] * len(combos)
        for index, combo in enumerate(self._combos):
            lookup[sum(s * k for s, k in zip(combo, strides))] = index
        self._strides = strides
        bins["_lookup"] = lookup
        # constants of the design, as numpy arrays of torch's dtypes (float32 bounds, int64
        # lookup), and as lists for the one-env path: the index is a couple of dozen
        # operations on a few numbers, in numpy about a microsecond each, in torch several,
        # once per primitive step
        self._bins = {k: torch.tensor(v).numpy() for k, v in bins.items()}
        self._bins["lists"] = {k: v.tolist() for k, v in self._bins.items()}

    @property
    def num_states(self) -> int:
        """The number of discrete states (the size of the Q-table's state axis)."""
        return len(self._combos)

    @property
    def num_visible_states(self) -> int:
        """How many of them have every object in view (243 for ball and goal)."""
        return sum(all(s < self._visible[o] for s, o in zip(c, self.objects)) for c in self._combos)

    def decode(self, index: int) -> dict[str, tuple[str, ...]]:
        """The named sub-state of each object for a state ``index``.

        In-view sub-states are ``(position, size)``, plus orientation for the goal, and one
        bin name for the alignment; out-of-view ones are ``("lost", side)``, ``("lost",)`` or
        ``("occluded",)``.
        """
        if not 0 <= int(index) < self.num_states:
            raise ValueError(f"State index must be in [0, {self.num_states}), got {index}.")
        combo = self._combos[int(index)]
        return {o: self.substates[o][s] for o, s in zip(self.objects, combo)}

    def digits(self, index: int) -> dict[str, tuple[int, ...] | None]:
        """The bin numbers of each in-view sub-state of ``index`` (``None`` for out of view).

        The counterpart of :meth:`decode` for code that compares bins: ``(position, size)``
        (and orientation for the goal) as 0-based bin numbers, ``(bin,)`` for the alignment.
        """
        out = {}
        for o, sub in self.decode(index).items():
            in_view = sub[0] not in ("lost", "occluded")
            out[o] = tuple(d.index(n) for d, n in zip(self.dims[o], sub)) if in_view else None
        return out

    def encode(self, substates: Mapping[str, Sequence[str]]) -> int:
        """The state index of named sub-states, the inverse of :meth:`decode`."""
        if set(substates) != set(self.objects):
            raise ValueError(
                f"Need sub-states for exactly {self.objects}, got {sorted(substates)}."
            )
        flat = 0
        for o, stride in zip(self.objects, self._strides):
            names = tuple(substates[o])
            if names not in self.substates[o]:
                raise ValueError(f"{names!r} is not a sub-state of {o!r}: {self.substates[o]}.")
            flat += self.substates[o].index(names) * stride
        return int(self._bins["_lookup"][flat])

    def bounds(self, kind: str, obj: str | None = None) -> np.ndarray:
        """A copy of the design's bin boundaries, as the state index reads them.

        Args:
            kind: ``"position"`` or ``"size"`` (of ``obj``), ``"orientation"`` (the goal's) or
                ``"alignment"``.
            obj: the object, for ``position`` and ``size`` (``ball``, ``goal``, ``keeper``).

        Example:
            >>> DiscretizeState(position_bounds=(-0.2, 0.2)).bounds("position", "ball")
            array([-0.2,  0.2], dtype=float32)
        """
        if kind in ("position", "size"):
            if obj not in BLOB_OBJECTS:
                raise ValueError(f"bounds({kind!r}) needs obj, one of {BLOB_OBJECTS}; got {obj!r}.")
            return self._bins[f"_{kind}_{obj}"].copy()
        if kind in ("orientation", "alignment"):
            return self._bins[f"{kind}_bounds"].copy()
        raise ValueError(
            f"Unknown bounds kind {kind!r}; allowed: position, size, orientation, alignment."
        )

    def _tables(self) -> dict[str, np.ndarray]:
        """The design's bounds and lookup table (constants set at construction)."""
        return self._bins

    def _memory(self, blobs: torch.Tensor, previous: torch.Tensor | None) -> torch.Tensor:
        memory = self._memory_np(self._tables(), _numpy(blobs), _numpy(previous))
        return torch.from_numpy(memory).to(blobs.device)

    @staticmethod
    def _seen(blobs: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Whether an object (or the alignment's pair) is in view, and its remembered value."""
        if name == ALIGNMENT:
            both = (blobs[..., BLOB_INDEX["ball_present"]] > 0.5) & (
                blobs[..., BLOB_INDEX["goal_present"]] > 0.5
            )
            half = (blobs[..., BLOB_INDEX["goal_x"]] - blobs[..., BLOB_INDEX["ball_x"]]) / 2
            return both, half
        return blobs[..., BLOB_INDEX[f"{name}_present"]] > 0.5, blobs[..., BLOB_INDEX[f"{name}_x"]]

    def _memory_np(self, t, blobs: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        seen = [self._seen(blobs, o) for o in self.objects]
        present = np.stack([p for p, _ in seen], -1)
        value = np.stack([v for _, v in seen], -1)
        fallback = np.float32(0.0) if previous is None else previous
        return np.where(present, value, fallback).astype(np.float32, copy=False)

    def state_index(self, blobs: torch.Tensor, memory: torch.Tensor | None = None) -> torch.Tensor:
        """The state index (int64, ``blobs.shape[:-1]``) of ``blobs``.

        Args:
            blobs: ``(..., len(BLOB_FIELDS))`` blob features.
            memory: the last-seen ``x`` of each object (the alignment for ``"alignment"``),
                ``(..., len(objects))``, already updated with ``blobs``; ``None`` for none
                seen before.
        """
        index = self._index_np(self._tables(), _numpy(blobs), _numpy(memory))
        return torch.from_numpy(index).to(blobs.device)

    def _index_np(self, t, blobs: np.ndarray, memory: np.ndarray | None) -> np.ndarray:
        if memory is None:
            memory = self._memory_np(t, blobs, None)
        # in double precision, as the one-step path (:meth:`_scalar`) computes on Python floats
        blobs = blobs.astype(np.float64)
        flat = np.zeros(blobs.shape[:-1], np.int64)
        for k, (name, stride) in enumerate(zip(self.objects, self._strides)):
            present, value = self._seen(blobs, name)
            # a value's bin is the number of boundaries at or below it
            if name == ALIGNMENT:
                difference = value
                if self.fov is not None:  # degrees of bearing, from the image x of each
                    half = math.tan(math.radians(self.fov[0]) / 2)
                    ball = np.arctan(blobs[..., BLOB_INDEX["ball_x"]] * half)
                    goal = np.arctan(blobs[..., BLOB_INDEX["goal_x"]] * half)
                    difference = np.degrees(goal - ball)
                sub = (difference[..., None] >= t["alignment_bounds"]).sum(-1)
            else:
                sizes = t[f"_size_{name}"]
                position = (value[..., None] >= t[f"_position_{name}"]).sum(-1)
                height = blobs[..., BLOB_INDEX[f"{name}_size"]]
                if self.fov is not None:
                    # off the axis, a column's rays are longer: the same object spans more
                    # rows, by the secant of its bearing
                    across = value * math.tan(math.radians(self.fov[0]) / 2)
                    height = height / np.sqrt(1 + across * across)
                size = (height[..., None] >= sizes).sum(-1)
                sub = position * (len(sizes) + 1) + size
                if name == "goal":
                    bounds = t["orientation_bounds"]
                    ratio = blobs[..., BLOB_INDEX[_ORIENTATION_FIELDS[self.orientation]], None]
                    sub = sub * (len(bounds) + 1) + (ratio >= bounds).sum(-1)
            last = memory[..., k]
            hidden = np.full_like(sub, self._visible[name])
            if self.lost == "side":
                hidden = hidden + (last >= 0)
            if self.occluded and name == "ball":
                keeper_x = blobs[..., BLOB_INDEX["keeper_x"]]
                half = blobs[..., BLOB_INDEX["keeper_width"]]  # normalised half-extent
                covered = (blobs[..., BLOB_INDEX["keeper_present"]] > 0.5) & (
                    np.abs(last - keeper_x) <= half
                )
                hidden = np.where(covered, self._visible[name] + len(_LOST[self.lost]), hidden)
            flat = flat + np.where(present, sub, hidden) * stride
        return np.asarray(t["_lookup"][flat], dtype=np.int64)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        blobs = next_tensordict.get(self.in_keys[0])
        tables, values, memory = self._tables(), _numpy(blobs), None
        if self.needs_memory:
            previous = _numpy(next_tensordict.get(self.memory_key, None))
            memory = self._memory_np(tables, values, previous)
            next_tensordict.set(self.memory_key, torch.from_numpy(memory).to(blobs.device))
        index = torch.from_numpy(self._index_np(tables, values, memory))
        next_tensordict.set(self.out_keys[0], index.to(blobs.device))
        return next_tensordict

    def reset_memory(self, blobs: np.ndarray) -> np.ndarray:
        """The last-seen memory a reset writes for ``blobs``, with nothing seen before it.

        Where :meth:`step_arrays` starts from (as ``previous[memory_key]``) on the numpy path.

        Args:
            blobs: ``(..., len(BLOB_FIELDS))`` blob features.
        """
        return self._memory_np(self._tables(), np.asarray(blobs), None)

    def step_arrays(self, previous: Mapping[str, np.ndarray], arrays: dict[str, np.ndarray]):
        """What :meth:`_step` does, on numpy arrays: write the state (and memory) into ``arrays``.

        The numpy path of :class:`~reverie.transforms.primitives.RepeatUntilStateChange`.

        Args:
            previous: the last step's arrays, holding the memory that carries on.
            arrays: the env's step outputs; the state index goes in under ``out_keys[0]``.
        """
        tables, memory = self._tables(), None
        blobs = arrays[self.in_keys[0]]
        if blobs.ndim == 1:  # one env, one step: on Python floats, 18x faster here
            last = previous[self.memory_key].tolist() if self.needs_memory else None
            memory, index = self._scalar(tables, blobs.tolist(), last)
            if self.needs_memory:
                arrays[self.memory_key] = np.array(memory, np.float32)
            arrays[self.out_keys[0]] = np.array(index, np.int64)
            return
        if self.needs_memory:
            memory = self._memory_np(tables, blobs, previous[self.memory_key])
            arrays[self.memory_key] = memory
        arrays[self.out_keys[0]] = self._index_np(tables, blobs, memory)

    def _scalar(self, t, blobs: list[float], previous: list[float] | None):
        """The memory and state index of one blob vector, as :meth:`_index_np` computes them."""
        lists = t["lists"]
        half = math.tan(math.radians(self.fov[0]) / 2) if self.fov is not None else None
        memory, flat = [], 0
        for k, (name, stride) in enumerate(zip(self.objects, self._strides)):
            if name == ALIGNMENT:
                present = blobs[BLOB_INDEX["ball_present"]] > 0.5
                present = present and blobs[BLOB_INDEX["goal_present"]] > 0.5
                ball, goal = blobs[BLOB_INDEX["ball_x"]], blobs[BLOB_INDEX["goal_x"]]
                value = (goal - ball) / 2
                difference = value
                if half is not None:
                    difference = math.degrees(math.atan(goal * half) - math.atan(ball * half))
                sub = bisect.bisect_right(lists["alignment_bounds"], difference)
            else:
                present = blobs[BLOB_INDEX[f"{name}_present"]] > 0.5
                value = blobs[BLOB_INDEX[f"{name}_x"]]
                sizes = lists[f"_size_{name}"]
                height = blobs[BLOB_INDEX[f"{name}_size"]]
                if half is not None:
                    height = height / math.sqrt(1 + (value * half) ** 2)
                sub = bisect.bisect_right(lists[f"_position_{name}"], value) * (len(sizes) + 1)
                sub += bisect.bisect_right(sizes, height)
                if name == "goal":
                    bounds = lists["orientation_bounds"]
                    ratio = blobs[BLOB_INDEX[_ORIENTATION_FIELDS[self.orientation]]]
                    sub = sub * (len(bounds) + 1) + bisect.bisect_right(bounds, ratio)
            # float32, as the array path keeps it
            last = float(np.float32(value)) if present else (previous or [0.0] * 4)[k]
            memory.append(last)
            if not present:
                sub = self._visible[name] + (self.lost == "side" and last >= 0)
                if self.occluded and name == "ball":
                    covered = (
                        blobs[BLOB_INDEX["keeper_present"]] > 0.5
                        and abs(last - blobs[BLOB_INDEX["keeper_x"]])
                        <= blobs[BLOB_INDEX["keeper_width"]]
                    )
                    if covered:
                        sub = self._visible[name] + len(_LOST[self.lost])
            flat += sub * stride
        return memory, lists["_lookup"][flat]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the state index of ``tensordict`` (replay-buffer use), reading its memory."""
        return self._call(tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        if self.needs_memory:
            next_tensordict.set(self.memory_key, tensordict.get(self.memory_key))
        return self._call(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        if not self.needs_memory:
            return self._call(tensordict_reset)
        # the memory starts afresh from the first observation of the episode
        tensordict_reset = self._call(tensordict_reset.exclude(self.memory_key))
        previous = None if tensordict is None else tensordict.get(self.memory_key, None)
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if previous is not None and mask is not None:
            # on a partial reset, the elements that were not reset keep their memory
            keep = ~mask.reshape(*previous.shape[:-1], -1).any(-1, keepdim=True)
            fresh = tensordict_reset.get(self.memory_key)
            tensordict_reset.set(self.memory_key, torch.where(keep, previous, fresh))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Add the state index (and the memory of last-seen positions) to the spec."""
        blobs = observation_spec[self.in_keys[0]]
        batch, device = blobs.shape[:-1], blobs.device
        observation_spec[self.out_keys[0]] = Categorical(
            self.num_states, shape=batch, dtype=torch.int64, device=device
        )
        if self.needs_memory:
            observation_spec[self.memory_key] = Bounded(
                -1.0, 1.0, shape=(*batch, len(self.objects)), device=device
            )
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(objects={self.objects}, num_states={self.num_states}, "
            f"lost={self.lost!r}, occluded={self.occluded}, in_keys={self.in_keys}, "
            f"out_keys={self.out_keys})"
        )
