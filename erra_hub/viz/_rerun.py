"""The one place that imports rerun-sdk, lazily, with an error that says what to install."""

from __future__ import annotations

from types import ModuleType

INSTALL_HINT = (
    "rerun-sdk is not installed; erra_hub.viz needs it. It comes with LeRobot's viz extra: "
    "pip install 'lerobot[viz]>=0.6.1,<0.7' (or pip install 'rerun-sdk>=0.24,<0.34')"
)


def require_rerun() -> ModuleType:
    """Returns the ``rerun`` module.

    Raises:
        ImportError: rerun-sdk is missing, with the install command in the message.
    """
    try:
        import rerun
    except ImportError as e:  # pragma: no cover - rerun ships with lerobot[viz] in this package
        raise ImportError(INSTALL_HINT) from e
    return rerun
