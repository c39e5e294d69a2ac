"""Reverie's networks and policies: ``from reverie.modules import VAE, WorldModel``.

Each name is imported from its submodule on first use. The VAE's and the world model's
convolutional encoders share the names ``ConvEncoder`` and ``ConvDecoder``, so those stay in
:mod:`reverie.modules.vae` and :mod:`reverie.modules.world_model`.
"""

from __future__ import annotations

from reverie._lazy import lazy_exports

# name -> submodule
_EXPORTS = {
    "ConcatMLP": "actor_critic",
    "make_goal_actor": "actor_critic",
    "make_goal_critic": "actor_critic",
    "Discriminator": "discriminator",
    "make_discriminator": "discriminator",
    "PixelEncoder": "encoders",
    "PixelQNetwork": "encoders",
    "make_pixel_policy": "encoders",
    "one_hot_actor": "encoders",
    "Handover": "handover",
    "QTable": "qtable",
    "BoltzmannPolicy": "qtable",
    "SumQ": "qtable",
    "SwitchQ": "qtable",
    "StateTemperature": "qtable",
    "combine_tables": "qtable",
    "VAE": "vae",
    "WorldModelSize": "world_model",
    "WORLD_MODEL_SIZES": "world_model",
    "world_model_size": "world_model",
    "RSSM": "world_model",
    "RunningStandardize": "world_model",
    "WorldModel": "world_model",
    "Features": "world_model",
    "make_dreamer_actor": "world_model",
    "make_dreamer_critic": "world_model",
    "WorldModelPolicy": "world_model",
    "RecurrentWorldModelPolicy": "world_model",
    "rssm_state_primer": "world_model",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
