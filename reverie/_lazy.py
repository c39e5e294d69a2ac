"""Package faces that import their submodules on first use.

``from reverie.transforms import VAEEncode`` imports ``reverie.transforms.latent`` and nothing
else, so that a Crafter user's import never loads MuJoCo and the other way round.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, exports: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A package's ``__getattr__`` and ``__dir__`` for ``exports`` (name -> submodule).

    Args:
        package: the package's ``__name__``.
        exports: each public name and the submodule (relative to ``package``) defining it.
    """

    def __getattr__(name: str) -> Any:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{exports[name]}"), name)

    def __dir__() -> list[str]:
        return sorted(exports)

    return __getattr__, __dir__
