"""The one place that imports pyrealsense2, with errors that say how to fix a missing library."""

from __future__ import annotations

from types import ModuleType

from armo.realsense.errors import RealSenseUnavailableError

__all__ = ["import_pyrealsense2", "pyrealsense2_version"]

#: The command that installs the system library pyrealsense2 needs (Debian, Ubuntu).
LIBUSB_INSTALL_COMMAND = "sudo apt-get update && sudo apt-get install -y libusb-1.0-0"


def import_pyrealsense2() -> ModuleType:
    """Returns the ``pyrealsense2`` module, or raises :class:`RealSenseUnavailableError`.

    The error names what is missing: the Python package (``pip install pyrealsense2``) or the
    system's libusb, which the package loads when it is imported.
    """
    try:
        import pyrealsense2
    except ImportError as error:
        message = str(error)
        if "libusb" in message or "cannot open shared object" in message:
            raise RealSenseUnavailableError(
                f"pyrealsense2 cannot be imported because a system library is missing ({message}); "
                f"install libusb with: {LIBUSB_INSTALL_COMMAND}"
            ) from error
        raise RealSenseUnavailableError(
            f"pyrealsense2 is not installed ({message}); install it with: pip install pyrealsense2 "
            f"(it also needs the system's libusb: {LIBUSB_INSTALL_COMMAND})"
        ) from error
    # the wheel's package re-exports the compiled module's names
    return pyrealsense2


def pyrealsense2_version() -> str:
    """The installed pyrealsense2's version, e.g. ``"2.59.1.11053"`` (older wheels lack ``__version__``)."""
    rs = import_pyrealsense2()
    version = getattr(rs, "__version__", None)
    if version:
        return str(version)
    from importlib.metadata import PackageNotFoundError, version as distribution_version

    try:
        return distribution_version("pyrealsense2")
    except PackageNotFoundError:
        return "unknown"
