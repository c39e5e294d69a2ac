"""The soccer env's palette and blob layout: what its camera paints, and how blobs are laid out.

The soccer env (:mod:`reverie.envs.soccer`) renders every object in one flat colour
(:data:`SOCCER_COLORS`) and computes ``blobs`` features laid out as :data:`BLOB_FIELDS`;
:class:`~reverie.transforms.vision.ColorBlobs` segments the same colours from pixels into the
same layout. They live here, beside the env, so that the env imports no transform; this module
imports no simulator. The layout is described in :mod:`reverie.transforms.vision`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.data import Bounded

__all__ = [
    "BLOB_OBJECTS",
    "BLOB_FIELDS",
    "BLOB_INDEX",
    "COLOR_CLASSES",
    "SOCCER_COLORS",
    "blob_spec",
]

#: The objects that have blob entries, in the order of :data:`BLOB_FIELDS`.
BLOB_OBJECTS: tuple[str, ...] = ("ball", "goal", "keeper")
_PER_OBJECT = ("present", "x", "y", "size", "width")
#: Names of the entries of the ``blobs`` vector (see the module docstring).
BLOB_FIELDS: tuple[str, ...] = (
    *(f"ball_{f}" for f in _PER_OBJECT),
    *(f"goal_{f}" for f in _PER_OBJECT),
    "goal_orientation",
    *(f"keeper_{f}" for f in _PER_OBJECT),
    "goal_shape",
)
#: Position of each entry of :data:`BLOB_FIELDS` in the ``blobs`` vector.
BLOB_INDEX: dict[str, int] = {name: i for i, name in enumerate(BLOB_FIELDS)}
#: The colour classes segmented, in order; the goal blob is the union of the last three but one.
COLOR_CLASSES: tuple[str, ...] = ("ball", "goal", "left_post", "right_post", "keeper")
#: The uint8 RGB colour the soccer env renders each class in (flat, unlit).
SOCCER_COLORS: dict[str, tuple[int, int, int]] = {
    "ball": (255, 120, 0),
    "goal": (30, 60, 230),
    "left_post": (150, 210, 255),
    "right_post": (10, 20, 120),
    "keeper": (220, 30, 30),
}


def blob_spec(shape: Sequence[int] = (), device: torch.device | str | None = None) -> Bounded:
    """The spec of a ``blobs`` entry with batch shape ``shape``: float32, bounded per field."""
    low = torch.zeros(len(BLOB_FIELDS))
    for name in BLOB_FIELDS:
        if name.endswith(("_x", "_y", "orientation")):
            low[BLOB_INDEX[name]] = -1.0
    high = torch.ones(len(BLOB_FIELDS))
    shape = (*shape, len(BLOB_FIELDS))
    return Bounded(low.expand(shape), high.expand(shape), shape=shape, device=device)
