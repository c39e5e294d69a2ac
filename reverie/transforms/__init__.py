"""Reverie's TorchRL transforms, for any TorchRL env: ``from reverie.transforms import VAEEncode``.

Each name is imported from its submodule on first use, so importing the package loads no
simulator (no MuJoCo, no Crafter).
"""

from __future__ import annotations

from reverie._lazy import lazy_exports

# name -> submodule
_EXPORTS = {
    "EasyMissions": "curriculum",
    "mission_stages": "curriculum",
    "GoalRelabel": "goals",
    "RELABEL_SOURCES": "goals",
    "RelabelSource": "goals",
    "StateGoalSpace": "goals",
    "VAEEncode": "latent",
    "LatentGoalSampler": "latent",
    "RepeatUntilStateChange": "primitives",
    "MergeStates": "primitives",
    "PreviousAction": "primitives",
    "latent_distance": "rewards",
    "LatentDistanceReward": "rewards",
    "AIL_REWARDS": "rewards",
    "discriminator_reward": "rewards",
    "DiscriminatorReward": "rewards",
    "BLOB_OBJECTS": "vision",
    "BLOB_FIELDS": "vision",
    "BLOB_INDEX": "vision",
    "COLOR_CLASSES": "vision",
    "SOCCER_COLORS": "vision",
    "blob_features": "vision",
    "blob_spec": "vision",
    "ALIGNMENT": "vision",
    "DEFAULT_FOV": "vision",
    "DEFAULT_POSITION_DEGREES": "vision",
    "DEFAULT_SIZE_BOUNDS": "vision",
    "DEFAULT_SIZE_DEGREES": "vision",
    "ColorBlobs": "vision",
    "DiscretizeState": "vision",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
