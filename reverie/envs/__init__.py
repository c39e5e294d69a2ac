"""TorchRL environments and their registry.

Every env here is a TorchRL ``EnvBase`` with uint8 ``pixels`` (H, W, 3) and the true
low-dimensional ``state`` kept for oracles and evaluation. Build them by name with
:func:`make_env`.
"""

from __future__ import annotations

import importlib
import inspect

from torchrl.envs import EnvBase

from reverie.envs.metrics import achievement_table, crafter_score

# name -> submodule, beside the env classes: Crafter's scripted experts and loop counter
_EXPORTS = {
    "CircleExpert": "crafter_experts",
    "SurvivalExpert": "crafter_experts",
    "WoodExpert": "crafter_experts",
    "count_loops": "crafter_experts",
    "LOOP_MOVES": "crafter_experts",
}

__all__ = ["ENVS", "make_env", "env_kwargs", "crafter_score", "achievement_table"]
__all__ += ["CrafterEnv", "DMCEnv", "JacoEnv", "SoccerShootEnv"]  # imported on first use
__all__ += sorted(_EXPORTS)

# name -> (module, class). Imported on demand so that Crafter users never load MuJoCo.
ENVS: dict[str, tuple[str, str]] = {
    "crafter": ("reverie.envs.crafter", "CrafterEnv"),
    "dmc": ("reverie.envs.dmc", "DMCEnv"),
    "jaco": ("reverie.envs.jaco", "JacoEnv"),
    "soccer_shoot": ("reverie.envs.soccer", "SoccerShootEnv"),
}


def __getattr__(name: str):
    """The env classes and experts, on first use: ``from reverie.envs import CrafterEnv``."""
    for module, cls in ENVS.values():
        if cls == name:
            return getattr(importlib.import_module(module), cls)
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


def _env_class(name: str) -> type[EnvBase]:
    if name not in ENVS:
        allowed = ", ".join(sorted(ENVS))
        raise ValueError(f"Unknown env {name!r}. Allowed envs: {allowed}.")
    module, cls = ENVS[name]
    return getattr(importlib.import_module(module), cls)


def env_kwargs(name: str) -> list[str]:
    """Return the keyword arguments that env ``name`` accepts.

    Args:
        name: a key of :data:`ENVS`.
    """
    params = inspect.signature(_env_class(name).__init__).parameters
    return [p for p in params if p != "self" and params[p].kind is inspect.Parameter.KEYWORD_ONLY]


def make_env(name: str, **kwargs) -> EnvBase:
    """Build the env registered as ``name``.

    Args:
        name: one of ``crafter``, ``dmc``, ``jaco``, ``soccer_shoot``.
        **kwargs: the env's keyword arguments; an unknown one raises ``TypeError`` listing
            the allowed ones.

    Example:
        >>> env = make_env("crafter", size=64, length=500, seed=0)
        >>> td = env.rollout(3)
    """
    allowed = env_kwargs(name)
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise TypeError(
            f"Unknown keyword(s) {', '.join(map(repr, unknown))} for env {name!r}. "
            f"Allowed: {', '.join(allowed)}."
        )
    return _env_class(name)(**kwargs)
