"""Lazy re-exports of a package's names (PEP 562), so that importing one light module of
a package does not load its heavy ones (issue 23: the page's process loads neither
Pinocchio nor the compiled kernels).

A package's ``__init__`` maps each public name to the module that defines it and calls
:func:`lazy_exports`; ``from package import Name`` then imports that module alone, at
first use. Type checkers see the names through an ``if TYPE_CHECKING:`` import block.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: Mapping[str, str]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` for ``exports``.

    Args:
        package: The package's ``__name__``.
        exports: Public name -> the module (absolute name) it is imported from.
    """

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *exports})

    return __getattr__, __dir__
