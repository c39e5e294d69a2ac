"""Reverie's TorchRL loss modules: ``from reverie.losses import VAELoss``.

Each name is imported from its submodule on first use.
"""

from __future__ import annotations

from reverie._lazy import lazy_exports

# name -> submodule
_EXPORTS = {
    "DiscriminatorLoss": "ail",
    "make_world_model_loss": "dreamer",
    "lambda_returns": "dreamer",
    "DreamerBehaviourLoss": "dreamer",
    "WorldModelReward": "dreamer",
    "TabularQLoss": "tabular_q",
    "multi_step": "tabular_q",
    "LeanTD3Loss": "td3",
    "ForeachSoftUpdate": "td3",
    "VAELoss": "vae",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
