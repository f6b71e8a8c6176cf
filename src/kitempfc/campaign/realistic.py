"""Realistic runs in a campaign: the ``[realistic]`` table of a spec, generic over the fields of RealisticSetup.

A spec with a ``[realistic]`` table flies :class:`~kitempfc.sim.realistic.RealisticSetup` set-ups
(the loop of :func:`~kitempfc.sim.realistic.build_loop`) instead of a scenario's loop. The keys of the
table, of a controller entry's ``realistic`` table and the targets ``realistic.<field>`` of ``[vary]``
are the set-up's field names; a value has the TOML type of the field's annotation (the default's
type where an annotation cannot be resolved):

* an enum field takes a member's name (``plant = "POINT_MASS"``, ``controller = "WIND_FRAME"``);
* a float field a number (``inf`` or ``nan`` too: the set-up says whether the field allows it);
* an int field a whole number (also a float without a fractional part, as ``[vary]`` values are);
* a bool field ``true`` or ``false``, a str field a string; a union takes any of its members.

Everything is read from :func:`dataclasses.fields` and the annotations, so a field added to
RealisticSetup, or a member added to one of its enums, is a key or a value of a spec without a
change here. Each set-up is validated by RealisticSetup itself (its ranges and rules).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import types
import typing
from collections.abc import Mapping
from typing import Any

from ..errors import ConfigurationError
from ..sim.realistic import RealisticSetup
from ._parse import Options, Table, text
from .controllers import ControllerSpec
from .variations import Variation, VariationKind

__all__ = [
    "REALISTIC_KIND",
    "check_variation",
    "default_controller",
    "field_names",
    "field_types",
    "parse_controller",
    "parse_table",
    "plain_value",
    "setup_of",
    "setup_value",
]

#: ``kind`` of the controllers of a realistic spec (the controller is the set-up's ``controller`` field).
REALISTIC_KIND = "realistic"
#: Label of the one controller entry of a realistic spec without ``[[controllers]]``.
DEFAULT_LABEL = "realistic"
#: Keys of a controller entry of a realistic spec.
CONTROLLER_KEYS = ("name", "realistic")

_MISMATCH = object()


@functools.cache
def field_types() -> dict[str, Any]:
    """The settable fields of RealisticSetup and their types (annotations, else the default's type)."""
    try:
        hints = typing.get_type_hints(RealisticSetup)
    except (NameError, TypeError):  # an annotation that does not resolve: the defaults' types below
        hints = {}
    out: dict[str, Any] = {}
    for f in dataclasses.fields(RealisticSetup):
        if not f.init:
            continue
        tp = hints.get(f.name)
        if tp is None and f.default is not dataclasses.MISSING:
            tp = type(f.default)
        out[f.name] = tp
    return out


def field_names() -> tuple[str, ...]:
    """The settable fields of RealisticSetup, in their order."""
    return tuple(field_types())


def _members(tp: Any) -> tuple[Any, ...]:
    """The types a value of the annotation ``tp`` may have (a union's members without ``None``)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return tuple(a for a in typing.get_args(tp) if a is not type(None))
    return (tp,)


def _convert(tp: Any, value: Any) -> Any:
    """``value`` as a value of the type ``tp``, or ``_MISMATCH``."""
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, str) and value in tp.__members__:
            return tp[value]
        return value if isinstance(value, tp) else _MISMATCH
    if tp is bool:
        return value if isinstance(value, bool) else _MISMATCH
    if isinstance(value, bool):
        return _MISMATCH
    if tp is int:
        if isinstance(value, int):
            return value
        return int(value) if isinstance(value, float) and value.is_integer() else _MISMATCH
    if tp is float:
        return float(value) if isinstance(value, (int, float)) else _MISMATCH
    if tp is str:
        return value if isinstance(value, str) else _MISMATCH
    return _MISMATCH


def _allowed(tp: Any) -> str:
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return f"the name of a {tp.__name__} member: {', '.join(tp.__members__)}"
    return {
        bool: "true or false",
        int: "a whole number",
        float: "a number (inf or nan where the field allows it)",
        str: "a string",
    }.get(tp, f"nothing a spec can give (the field's type is {tp!r})")


def setup_value(key: str, name: str, value: Any) -> Any:
    """The value of the field ``name`` for ``value`` as a spec gives it (an enum member for its name).

    Raises :class:`~kitempfc.errors.ConfigurationError` naming ``key``, the value and what the
    field allows.
    """
    fields = field_types()
    if name not in fields:
        raise ConfigurationError(f"{key}: {name!r} is not a field of RealisticSetup; allowed: {', '.join(fields)}")
    members = _members(fields[name])
    for tp in members:
        out = _convert(tp, value)
        if out is not _MISMATCH:
            return out
    allowed = " or ".join(_allowed(tp) for tp in members)
    raise ConfigurationError(f"{key} = {value!r} does not fit the field {name} of RealisticSetup; allowed: {allowed}")


def plain_value(key: str, name: str, value: Any) -> Any:
    """:func:`setup_value` as plain data (an enum member as its name): the form that is hashed and recorded."""
    out = setup_value(key, name, value)
    return out.name if isinstance(out, enum.Enum) else out


def parse_table(data: Any, key: str) -> Options:
    """A table of field values (``[realistic]``, a controller's ``realistic``) as sorted ``(field, plain value)``."""
    t = Table(data, key)
    return tuple(sorted((name, plain_value(t.k(name), name, value)) for name, value in t.data.items()))


def parse_controller(data: Any, key: str) -> ControllerSpec:
    """A controller entry of a realistic spec: ``name`` and the fields its ``realistic`` table changes."""
    t = Table(data, key)
    label = text(t.k("name"), t.get("name"))
    other = sorted(set(t.data) - set(CONTROLLER_KEYS))
    if other:
        raise ConfigurationError(
            f"{', '.join(t.k(o) for o in other)}: unknown key(s) in a realistic spec, whose controllers are "
            f"set-ups (the controller variant is the field 'controller'); allowed in {key}: "
            f"{', '.join(CONTROLLER_KEYS)}"
        )
    return ControllerSpec(
        label=label, kind=REALISTIC_KIND, options=parse_table(t.get("realistic", {}), t.k("realistic"))
    )


def default_controller() -> ControllerSpec:
    """The controller entry of a realistic spec that gives none: the ``[realistic]`` set-up as it is."""
    return ControllerSpec(label=DEFAULT_LABEL, kind=REALISTIC_KIND)


def check_variation(v: Variation) -> None:
    """Refuse a ``[vary]`` entry whose kind or values do not fit its RealisticSetup field."""
    key = f"vary.{v.name}"
    name = v.target.parameter
    members = _members(field_types()[name])
    drawn_numbers = v.kind in (VariationKind.UNIFORM, VariationKind.NORMAL)
    if drawn_numbers and float not in members:
        raise ConfigurationError(
            f"{key}: kind {v.kind.value!r} draws real numbers; the field {name} takes "
            f"{' or '.join(_allowed(tp) for tp in members)}; allowed kinds for it: grid, list, choice"
            + (", seed" if int in members else "")
        )
    if v.kind is VariationKind.SEED and int not in members:
        raise ConfigurationError(f"{key}: kind 'seed' draws whole numbers; the field {name} is not a whole number")
    for i, x in enumerate(v.values):
        setup_value(f"{key}.values[{i}]", name, x)


def setup_of(
    base: Options,
    controller: ControllerSpec,
    values: Mapping[str, Any],
    *,
    seed: int,
    duration: float | None,
) -> RealisticSetup:
    """The set-up of one run: the defaults, ``seed`` and ``duration`` [s], the ``[realistic]`` table ``base``,
    the controller entry's fields and the varied ``values`` (by field), each replacing the ones before."""
    fields: dict[str, Any] = {"seed": seed}
    if duration is not None:
        fields["duration"] = duration
    for key, items in (("realistic", base), (f"controllers[{controller.label}].realistic", controller.options)):
        fields.update({name: setup_value(f"{key}.{name}", name, x) for name, x in items})
    fields.update({name: setup_value(f"vary target realistic.{name}", name, x) for name, x in values.items()})
    return RealisticSetup(**fields)
