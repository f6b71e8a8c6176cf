"""Small input-checking helpers shared by the configuration classes."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

    D = TypeVar("D", bound=DataclassInstance)


def positive(name: str, value: float, *, unit: str = "") -> float:
    """Return ``float(value)`` or raise if it is not a finite number > 0."""
    v = _finite(name, value, unit=unit)
    if not v > 0.0:
        raise ConfigurationError(f"{name} must be > 0{_u(unit)}, got {value!r}")
    return v


def nonnegative(name: str, value: float, *, unit: str = "") -> float:
    """Return ``float(value)`` or raise if it is not a finite number >= 0."""
    v = _finite(name, value, unit=unit)
    if not v >= 0.0:
        raise ConfigurationError(f"{name} must be >= 0{_u(unit)}, got {value!r}")
    return v


def finite(name: str, value: float, *, unit: str = "") -> float:
    """Return ``float(value)`` or raise if it is not a finite real number."""
    return _finite(name, value, unit=unit)


def positive_int(name: str, value: int) -> int:
    """Return ``value`` or raise if it is not an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigurationError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def angle_triple(name: str, raw: object, *, unit: str, nonzero: bool = False) -> tuple[float, float, float]:
    """One number or three, for ``(theta, phi, gamma)``, as three floats, each >= 0 (> 0 if ``nonzero``).

    Errors name the entry (``sigma_q[phi]``) and the unit.
    """
    a, b, c = entries(name, raw, ("theta", "phi", "gamma"), unit=unit, nonzero=nonzero)
    return (a, b, c)


def entries(
    name: str, raw: object, labels: tuple[str, ...], *, unit: str, nonzero: bool = False, scalar: bool = True
) -> tuple[float, ...]:
    """One number (if ``scalar``) or one per label, as floats, each >= 0 (> 0 if ``nonzero``).

    The per-entry standard deviations and noise densities of the configurations. Errors name
    the entry (``sigma_q[phi]``) and the unit.
    """
    n = len(labels)
    if scalar and isinstance(raw, (int, float, np.integer, np.floating)) and not isinstance(raw, bool):
        parts: tuple[object, ...] = (raw,) * n
    elif isinstance(raw, (tuple, list)):
        parts = tuple(raw)
    elif isinstance(raw, np.ndarray):
        parts = tuple(raw.reshape(-1))
    else:
        parts = ()
    if len(parts) != n:
        word = _COUNT[n] if n < len(_COUNT) else str(n)
        count = f"one number or {word}" if scalar else f"{word} numbers"
        raise ConfigurationError(f"{name} must be {count} ({', '.join(labels)}) in {unit}, got {raw!r}")
    check = positive if nonzero else nonnegative
    return tuple(check(f"{name}[{lab}]", p, unit=unit) for lab, p in zip(labels, parts, strict=True))  # type: ignore[arg-type]


_COUNT = ("none", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")


def seed(name: str, value: object) -> int:
    """Return ``int(value)`` or raise if it is not a seed: an integer >= 0 (numpy integers pass, ``bool`` does not)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ConfigurationError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def samples(
    name: str, seconds: float, dt: float, *, exact: bool = True, most: int | None = None, signed: bool = False
) -> int:
    """The duration ``seconds`` [s] >= 0 in whole samples of ``dt`` [s] > 0: the one rule of the library.

    ``d = floor(seconds / dt + 1/2)``, the nearest whole number, ties up (a tolerance of 1e-9 takes
    ``0.15 / 0.1`` as the tie it is meant to be). With ``exact`` the duration must be that ``d * dt``
    to 1e-9 relative; ``most`` bounds ``d``; ``signed`` admits a negative duration (a lag fitted
    to data may be a lead). Errors name ``name``, the value, the rule and what is allowed.
    """
    s = finite(name, seconds, unit="s") if signed else nonnegative(name, seconds, unit="s")
    h = positive(f"{name}: sample time dt", dt, unit="s")
    ratio = s / h
    d = math.floor(ratio + 0.5 + 1e-9)
    if exact and abs(ratio - d) > 1e-9 * max(abs(d), 1):
        raise ConfigurationError(
            f"{name} must be a whole multiple of the sample time dt = {h:g} s, got {seconds!r} s "
            f"({ratio:.6g} samples); allowed: d * dt for an integer d >= 0"
            + ("" if most is None else f" with d <= {most}")
        )
    if most is not None and d > most:
        raise ConfigurationError(
            f"{name} must be at most {most} samples of dt = {h:g} s ({most * h:.6g} s), got {seconds!r} s ({d} samples)"
        )
    return d


def replace_fields(obj: D, changes: Mapping[str, Any], *, noun: str = "field") -> D:
    """A copy of the dataclass ``obj`` with ``changes`` applied (validated again by its ``__post_init__``).

    The ``replace(**changes)`` of the frozen configurations. An unknown name raises a
    :class:`~kitempfc.errors.ConfigurationError` naming the class, the unknown names and the
    allowed ones; ``noun`` is what the class calls its fields (``"option"`` for solver options).
    """
    names = [f.name for f in dataclasses.fields(obj)]
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise ConfigurationError(f"{type(obj).__name__} has no {noun}(s) {unknown}; {noun}s: {', '.join(names)}")
    return dataclasses.replace(obj, **changes)


def vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite float vector of length ``size`` or raise."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be {size} real numbers, got {value!r}") from exc
    if arr.size != size:
        raise ConfigurationError(f"{name} must have {size} entries, got {arr.size}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError(f"{name} must be finite, got {value!r}")
    return arr


def _finite(name: str, value: float, *, unit: str = "") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a real number{_u(unit)}, got {value!r}") from exc
    if not math.isfinite(v):
        raise ConfigurationError(f"{name} must be finite{_u(unit)}, got {value!r}")
    return v


def _u(unit: str) -> str:
    return f" (in {unit})" if unit else ""
