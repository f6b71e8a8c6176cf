"""What the controllers share of their construction and of the controller contract.

:func:`controller_setup` checks the ``(path, kite, config)`` a controller is built with and fills
in the defaults; :func:`checked_options` does the same for an option object. :class:`ConfiguredController`
and :class:`HeadingRateCommand` implement the properties of
:class:`~kitempfc.control.types.PathFollowingController` that follow from ``config`` and the path.
"""

from __future__ import annotations

from typing import TypeVar

from ..errors import ConfigurationError
from ..ocp import MPFCConfig
from ..system.model import KiteParameters
from ..system.paths import Path
from ..system.plants import InputKind

__all__ = ["ConfiguredController", "HeadingRateCommand", "checked_options", "controller_setup", "require_path"]

_Options = TypeVar("_Options")


def require_path(path: object) -> Path:
    """``path`` if it is a :class:`~kitempfc.system.paths.Path`; else :class:`~kitempfc.errors.ConfigurationError`."""
    if not isinstance(path, Path):
        raise ConfigurationError(f"path must be a kitempfc.Path, got {type(path).__name__}")
    return path


def controller_setup(
    path: object, kite: KiteParameters | None, config: MPFCConfig | None
) -> tuple[KiteParameters, MPFCConfig]:
    """Check a controller's ``path``, ``kite`` and ``config`` (types only); the kite and the configuration,
    defaults (:class:`~kitempfc.system.model.KiteParameters` (), :class:`~kitempfc.ocp.config.MPFCConfig` ())
    for ``None``."""
    require_path(path)
    if kite is not None and not isinstance(kite, KiteParameters):
        raise ConfigurationError(f"kite must be a kitempfc.KiteParameters, got {type(kite).__name__}")
    if config is not None and not isinstance(config, MPFCConfig):
        raise ConfigurationError(f"config must be a kitempfc.MPFCConfig, got {type(config).__name__}")
    return (
        kite if kite is not None else KiteParameters(),
        config if config is not None else MPFCConfig(),
    )


def checked_options(options: _Options | None, kind: type[_Options]) -> _Options:
    """``options`` if it is a ``kind`` (``kind()`` for ``None``); else :class:`~kitempfc.errors.ConfigurationError`."""
    if options is not None and not isinstance(options, kind):
        raise ConfigurationError(f"options must be a {kind.__name__}, got {type(options).__name__}")
    return options if options is not None else kind()


class ConfiguredController:
    """The sampling time, the heading-rate bound and the path of a controller with ``config`` and ``_path``."""

    config: MPFCConfig
    _path: Path

    @property
    def dt(self) -> float:
        """Sampling time [s] (``config.dt``)."""
        return self.config.dt

    @property
    def u_gamma_max(self) -> float:
        """The heading-rate bound [rad/s] paths are checked against (``config.u_gamma_max``)."""
        return self.config.u_gamma_max

    @property
    def path(self) -> Path:
        """The path currently followed."""
        return self._path


class HeadingRateCommand(ConfiguredController):
    """A :class:`ConfiguredController` whose command ``u[1]`` is the heading rate ``u_gamma`` [rad/s]."""

    @property
    def command_kind(self) -> InputKind:
        """The command is the heading rate ``u_gamma``."""
        return InputKind.HEADING_RATE

    @property
    def command_bound(self) -> float:
        """The bound of ``|u_gamma|`` [rad/s] (``config.u_gamma_max``)."""
        return self.config.u_gamma_max
