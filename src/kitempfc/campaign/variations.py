"""The varied quantities of a campaign (``[vary.<name>]``): kinds, targets, and their parsing."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigurationError
from ._parse import MAX_RUNS, Table, number, text, whole

__all__ = ["DEFAULT_TARGETS", "DRAWN", "Target", "TargetKind", "Value", "Variation", "VariationKind", "parse_variation"]

#: Value of a parameter: a number or a string (``choice`` of names).
Value = float | str


class VariationKind(enum.Enum):
    """How a varied quantity takes its values.

    ``GRID``: every value, crossed with the other grids (Cartesian product); ``LIST``: one
    value per case, all lists of a spec zipped (equal lengths); ``UNIFORM``, ``NORMAL``,
    ``CHOICE``, ``SEED``: drawn for each sample from the sample's seed.
    """

    GRID = "grid"
    LIST = "list"
    UNIFORM = "uniform"
    NORMAL = "normal"
    CHOICE = "choice"
    SEED = "seed"


#: The kinds drawn at random per sample.
DRAWN = frozenset({VariationKind.UNIFORM, VariationKind.NORMAL, VariationKind.CHOICE, VariationKind.SEED})


class TargetKind(enum.Enum):
    """What a varied quantity sets: the initial state, the kite, a parameter of a set-up component or,
    in a realistic spec, a field of its set-up (:mod:`kitempfc.campaign.realistic`)."""

    INITIAL = "initial"
    KITE = "kite"
    PATH = "path"
    PLANT = "plant"
    WIND = "wind"
    SENSOR = "sensor"
    ESTIMATOR = "estimator"
    ACTUATOR = "actuator"
    REALISTIC = "realistic"


@dataclass(frozen=True)
class Target:
    """A settable quantity: ``kind`` and the parameter's name (``INITIAL``: ``theta``, ``phi`` or ``gamma``)."""

    kind: TargetKind
    parameter: str

    def __str__(self) -> str:
        return f"{self.kind.value}.{self.parameter}"


#: The target kinds of a spec flying a scenario's loop.
_SCENARIO_KINDS = tuple(k for k in TargetKind if k is not TargetKind.REALISTIC)
#: Targets of the varied quantities known by name (others give ``target = "wind.speed"`` etc.).
DEFAULT_TARGETS: dict[str, Target] = {
    "theta0": Target(TargetKind.INITIAL, "theta"),
    "phi0": Target(TargetKind.INITIAL, "phi"),
    "gamma0": Target(TargetKind.INITIAL, "gamma"),
    "wind_speed": Target(TargetKind.WIND, "speed"),
    "wind_direction": Target(TargetKind.WIND, "direction"),
    "turbulence_seed": Target(TargetKind.WIND, "seed"),
    "tether_length": Target(TargetKind.KITE, "tether_length"),
    "glide_ratio": Target(TargetKind.KITE, "glide_ratio"),
}


@dataclass(frozen=True)
class Variation:
    """One varied quantity (``[vary.<name>]``); the column ``p_<name>`` of the results.

    ``values`` for grid, list and choice; ``low``/``high`` [target's unit] for uniform
    (``low <= x < high``) and as optional clip bounds of normal; ``mean``/``std`` for normal.
    """

    name: str
    target: Target
    kind: VariationKind
    values: tuple[Value, ...] = ()
    low: float = math.nan
    high: float = math.nan
    mean: float = math.nan
    std: float = math.nan

    @property
    def is_string(self) -> bool:
        """Whether the values are strings (column of type string)."""
        return any(isinstance(x, str) for x in self.values)


def _target(key: str, name: str, raw: Any, realistic: tuple[str, ...] | None) -> Target:
    if realistic is not None:
        return _realistic_target(key, name, raw, realistic)
    if raw is None:
        if name not in DEFAULT_TARGETS:
            raise ConfigurationError(
                f"{key}.target is needed for {name!r} (a name without a default target); give "
                f"'<kind>.<field>' with kind one of {', '.join(k.value for k in _SCENARIO_KINDS)}, or use one of "
                f"the names {', '.join(DEFAULT_TARGETS)}"
            )
        return DEFAULT_TARGETS[name]
    given = text(f"{key}.target", raw)
    kind_text, _, fld = given.partition(".")
    kinds = {k.value: k for k in _SCENARIO_KINDS}
    if kind_text == TargetKind.REALISTIC.value:
        raise ConfigurationError(f"{key}.target {given!r}: a realistic target needs a [realistic] table in the spec")
    if kind_text not in kinds or not fld:
        raise ConfigurationError(
            f"{key}.target must be '<kind>.<field>' with kind one of {', '.join(kinds)}, got {given!r}"
        )
    kind = kinds[kind_text]
    if kind is TargetKind.INITIAL and fld not in ("theta", "phi", "gamma"):
        raise ConfigurationError(f"{key}.target {given!r}: the initial state's fields are theta, phi, gamma")
    if kind is TargetKind.KITE and fld not in ("glide_ratio", "tether_length"):
        raise ConfigurationError(f"{key}.target {given!r}: the kite's fields are glide_ratio, tether_length")
    return Target(kind, fld)


def _realistic_target(key: str, name: str, raw: Any, fields: tuple[str, ...]) -> Target:
    """The target of a realistic spec's quantity: ``realistic.<field>``, by default the field named ``name``."""
    if raw is None:
        if name not in fields:
            raise ConfigurationError(
                f"{key}.target is needed for {name!r} (not a field of the realistic set-up); give "
                f"'realistic.<field>' with field one of {', '.join(fields)}, or name the quantity after a field"
            )
        return Target(TargetKind.REALISTIC, name)
    given = text(f"{key}.target", raw)
    kind_text, _, fld = given.partition(".")
    if kind_text != TargetKind.REALISTIC.value or fld not in fields:
        raise ConfigurationError(
            f"{key}.target must be 'realistic.<field>' in a realistic spec, with field one of {', '.join(fields)}; "
            f"got {given!r}"
        )
    return Target(TargetKind.REALISTIC, fld)


def _values(key: str, raw: Any, *, strings: bool, infinite: bool = False) -> tuple[Value, ...]:
    """The values of a list; ``strings``: names allowed too; ``infinite``: ``inf`` allowed (set-up fields)."""
    if not isinstance(raw, list) or not raw:
        raise ConfigurationError(f"{key} must be a non-empty list, got {raw!r}")
    out: list[Value] = []
    for i, x in enumerate(raw):
        if (strings and isinstance(x, str)) or (infinite and isinstance(x, float) and math.isinf(x)):
            out.append(x)
        else:
            out.append(number(f"{key}[{i}]", x, rule="a finite number" + (" or a string" if strings else "")))
    if strings and len({type(x) for x in out}) > 1:
        raise ConfigurationError(f"{key} must be all numbers or all strings, got {raw!r}")
    return tuple(out)


_VARIATION_KEYS: dict[VariationKind, tuple[str, ...]] = {
    VariationKind.GRID: ("values", "start", "stop", "num"),
    VariationKind.LIST: ("values",),
    VariationKind.UNIFORM: ("low", "high"),
    VariationKind.NORMAL: ("mean", "std", "low", "high"),
    VariationKind.CHOICE: ("values",),
    VariationKind.SEED: (),
}


def parse_variation(name: str, data: Any, *, realistic: tuple[str, ...] | None = None) -> Variation:
    """The varied quantity ``[vary.<name>]``; ``realistic``: the set-up's field names in a realistic spec."""
    key = f"vary.{name}"
    if not name.isidentifier():
        raise ConfigurationError(f"{key}: a varied quantity's name must be an identifier (letters, digits, _)")
    t = Table(data, key)
    kinds = {k.value: k for k in VariationKind}
    kind_text = t.get("kind")
    if kind_text not in kinds:
        raise ConfigurationError(f"{t.k('kind')} must be one of {', '.join(kinds)}, got {kind_text!r}")
    kind = kinds[kind_text]
    target = _target(key, name, t.get("target"), realistic)
    t.done(("kind", "target", *_VARIATION_KEYS[kind]))
    values: tuple[Value, ...] = ()
    low = high = mean = std = math.nan
    if kind is VariationKind.GRID and not t.has("values"):
        missing = [k for k in ("start", "stop", "num") if not t.has(k)]
        if missing:
            raise ConfigurationError(f"{key}: a grid needs values = [...] or start, stop and num; missing {missing}")
        a, b = number(t.k("start"), t.get("start")), number(t.k("stop"), t.get("stop"))
        n = whole(t.k("num"), t.get("num"), 1, MAX_RUNS)
        values = tuple(a + (b - a) * i / (n - 1) if n > 1 else a for i in range(n))
    elif kind in (VariationKind.GRID, VariationKind.LIST, VariationKind.CHOICE):
        if kind is VariationKind.GRID and any(t.has(k) for k in ("start", "stop", "num")):
            raise ConfigurationError(f"{key}: give either values or start/stop/num, not both")
        strings = kind is not VariationKind.LIST or target.kind is TargetKind.REALISTIC  # enum members by name
        realistic_target = target.kind is TargetKind.REALISTIC  # the set-up field checks its own values
        values = _values(t.k("values"), t.get("values"), strings=strings, infinite=realistic_target)
    elif kind is VariationKind.UNIFORM:
        low, high = number(t.k("low"), t.get("low")), number(t.k("high"), t.get("high"))
        if not low < high:
            raise ConfigurationError(f"{key}: uniform needs low < high, got low = {low!r}, high = {high!r}")
    elif kind is VariationKind.NORMAL:
        mean = number(t.k("mean"), t.get("mean"))
        std = number(t.k("std"), t.get("std"), rule="a finite number >= 0")
        if std < 0:
            raise ConfigurationError(f"{t.k('std')} must be a finite number >= 0, got {std!r}")
        low = number(t.k("low"), t.get("low")) if t.has("low") else -math.inf
        high = number(t.k("high"), t.get("high")) if t.has("high") else math.inf
        if not low < high:
            raise ConfigurationError(f"{key}: normal clip bounds need low < high, got low = {low!r}, high = {high!r}")
    if kind is VariationKind.SEED and target.kind in (TargetKind.INITIAL, TargetKind.KITE):
        raise ConfigurationError(f"{key}: kind 'seed' sets a component's seed, not {target}")
    return Variation(name, target, kind, values, low, high, mean, std)
