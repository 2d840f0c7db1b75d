"""Optional dependencies, imported when a feature needs them (``import armo`` stays light)."""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["INSTALL_IO", "require"]

#: How to install the readers and exporters of other tools' formats.
INSTALL_IO = 'pip install "armo[io]"'


def require(module: str, purpose: str, error: type[Exception], install: str = INSTALL_IO) -> ModuleType:
    """Imports ``module`` for ``purpose`` ("reading SLEAP files"), or raises ``error`` saying how
    to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as cause:
        raise error(
            f"{purpose} needs the Python package {module.split('.')[0]!r}, which is not installed "
            f"({cause}); install it with: {install}"
        ) from cause
