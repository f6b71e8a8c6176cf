"""Campaign specification: a TOML file validated into frozen dataclasses (format: ``docs/campaigns.md``).

:func:`load_spec` reads a file, :func:`parse_spec` a mapping (what :mod:`tomllib` returns).
Every error is a :class:`~kitempfc.errors.ConfigurationError` naming the key by its dotted
path (``vary.wind_speed.low``), the value and what is allowed. The
:attr:`CampaignSpec.spec_hash` (SHA-256 of the canonical normalised spec, without the
output directory) identifies the campaign: the seeds of its runs derive from it and
``--resume`` refuses a directory holding another campaign.

A spec with a ``[realistic]`` table flies the realistic closed loop
(:class:`~kitempfc.sim.realistic.RealisticSetup`, :mod:`kitempfc.campaign.realistic`) instead of
a scenario's: its keys are the set-up's fields, ``[[controllers]]`` entries are optional and change
fields of it (``realistic = { controller = "WIND_FRAME" }``), and ``[vary]`` sets its fields.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

from ..analysis.metrics import DEFAULT_DWELL, DEFAULT_TOL
from ..errors import ConfigurationError
from ._parse import MAX_RUNS, Options, Table, number, option_value, options, text, whole
from .components import ComponentKind, component_names, has_component
from .controllers import ControllerSpec, controller_names
from .faults import FaultConfig
from .metrics import ALWAYS_KEPT, DEFAULT_METRICS, METRICS, REALISTIC_KEPT
from .realistic import check_variation, default_controller, field_names, parse_controller, parse_table, setup_of
from .variations import Target, TargetKind, Variation, VariationKind, parse_variation

__all__ = [
    "CampaignSpec",
    "ComponentSpec",
    "ControllerSpec",
    "SetupSpec",
    "Target",
    "TargetKind",
    "Variation",
    "VariationKind",
    "load_spec",
    "parse_spec",
]

#: The keys of a spec's top level.
TOP_LEVEL_KEYS = (
    "name",
    "description",
    "controllers",
    "setup",
    "vary",
    "samples",
    "duration",
    "metrics",
    "series",
    "seed",
    "faults",
    "output",
    "convergence",
    "realistic",
)
#: Longest simulated run [s].
MAX_DURATION = 1e5


@dataclass(frozen=True)
class ComponentSpec:
    """A set-up component: registered ``name`` and its parameters."""

    kind: ComponentKind
    name: str
    params: Options = ()


@dataclass(frozen=True)
class SetupSpec:
    """The flown set-up: an optional base scenario and components replacing its parts.

    Without ``scenario`` the base is the ``nominal`` scenario's (lemniscate h = pi/6,
    a = 0.2, 10 m/s wind along x, E = 5, L = 100 m, q0 = (0.8, 0, 1.5)).
    ``q0`` [rad] replaces the scenario's initial state; ``kite`` holds
    ``glide_ratio`` [-] and ``tether_length`` [m]; ``reel_rate`` [m/s] that of a
    single-phase path given by ``path``; ``dt`` [s] the simulator step (default the
    controller's sampling time).
    """

    scenario: str = "nominal"
    components: tuple[ComponentSpec, ...] = ()
    q0: tuple[float, float, float] | None = None
    kite: Options = ()
    reel_rate: float = 0.0
    dt: float | None = None

    def component(self, kind: ComponentKind) -> ComponentSpec | None:
        """The component of ``kind``, if the spec gives one."""
        for c in self.components:
            if c.kind is kind:
                return c
        return None


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign (see ``docs/campaigns.md`` for every key).

    ``realistic``: the ``[realistic]`` table as sorted ``(field, value)`` pairs (enum members by
    name), or ``None`` for a spec flying a scenario's loop (``setup``).
    """

    name: str
    controllers: tuple[ControllerSpec, ...]
    setup: SetupSpec
    variations: tuple[Variation, ...]
    samples: int
    duration: float | None
    metrics: tuple[str, ...]
    series: bool
    seed: int
    faults: FaultConfig
    output: str
    description: str = ""
    tol: float = DEFAULT_TOL
    dwell: float = DEFAULT_DWELL
    realistic: Options | None = None
    source: str = field(default="", compare=False, repr=False)

    @property
    def spec_hash(self) -> str:
        """SHA-256 (hex) of the canonical normalised spec (:meth:`canonical`)."""
        return hashlib.sha256(self.canonical().encode()).hexdigest()

    def canonical(self) -> str:
        """The normalised spec as compact JSON with sorted keys; the output directory is left out."""
        return json.dumps(_normal(self.normalised()), sort_keys=True, separators=(",", ":"))

    def normalised(self) -> dict[str, Any]:
        """The spec as plain data (defaults filled in), the form that is hashed and recorded."""
        data = self._normalised()
        if self.realistic is not None:  # its controllers are set-ups and it has no scenario set-up
            del data["setup"]
            data["controllers"] = [{"name": c.label, "realistic": dict(c.options)} for c in self.controllers]
            data["realistic"] = dict(self.realistic)
        return data

    def _normalised(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "controllers": [
                {
                    "name": c.label,
                    "kind": c.kind,
                    "config": dict(c.config),
                    "solver": dict(c.solver),
                    "options": dict(c.options),
                }
                for c in self.controllers
            ],
            "setup": {
                "scenario": self.setup.scenario,
                "components": {c.kind.value: {"name": c.name, **dict(c.params)} for c in self.setup.components},
                "q0": list(self.setup.q0) if self.setup.q0 is not None else None,
                "kite": dict(self.setup.kite),
                "reel_rate": self.setup.reel_rate,
                "dt": self.setup.dt,
            },
            "vary": {
                v.name: {
                    "target": str(v.target),
                    "kind": v.kind.value,
                    "values": list(v.values),
                    "low": v.low,
                    "high": v.high,
                    "mean": v.mean,
                    "std": v.std,
                }
                for v in self.variations
            },
            "samples": self.samples,
            "duration": self.duration,
            "metrics": list(self.metrics),
            "series": self.series,
            "seed": self.seed,
            "faults": self.faults.as_dict(),
            "convergence": {"tol": self.tol, "dwell": self.dwell},
        }

    @property
    def metric_columns(self) -> tuple[str, ...]:
        """Metric names kept (the spec's, then those always kept)."""
        extra = [m for m in ALWAYS_KEPT if m not in self.metrics]
        extra += [m for m in self.faults.metric_names() if m not in self.metrics and m not in extra]
        if self.realistic is not None:
            extra += [m for m in REALISTIC_KEPT if m not in self.metrics and m not in extra]
        return (*self.metrics, *extra)


def _normal(x: Any) -> Any:
    """JSON-safe form: non-finite floats as strings, integral floats kept as floats (``1.0``)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else repr(x)
    if isinstance(x, dict):
        return {k: _normal(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_normal(v) for v in x]
    return x


def _controller(data: Any, key: str) -> ControllerSpec:
    t = Table(data, key)
    label = text(t.k("name"), t.get("name"))
    kind = text(t.k("kind"), t.get("kind", label))
    if kind not in controller_names():
        raise ConfigurationError(
            f"{t.k('kind')} = {kind!r} is not a registered controller; allowed: {', '.join(controller_names())}"
        )
    spec = ControllerSpec(
        label=label,
        kind=kind,
        config=options(t.get("config", {}), t.k("config")),
        solver=options(t.get("solver", {}), t.k("solver")),
        options=options(t.get("options", {}), t.k("options")),
    )
    t.done(("name", "kind", "config", "solver", "options"))
    return spec


def _setup(data: Any) -> SetupSpec:
    from ..sim.scenarios import EXTENSION_SCENARIOS, SCENARIOS

    t = Table(data, "setup")
    scenario = text(t.k("scenario"), t.get("scenario", "nominal"))
    if scenario not in SCENARIOS or scenario in EXTENSION_SCENARIOS:
        raise ConfigurationError(f"setup.scenario = {scenario!r} is not a scenario; allowed: {', '.join(SCENARIOS)}")
    components = []
    for kind in ComponentKind:
        if not t.has(kind.value):
            continue
        ct = Table(t.get(kind.value), t.k(kind.value))
        name = text(ct.k("name"), ct.get("name"))
        if not has_component(kind, name):
            raise ConfigurationError(
                f"{ct.k('name')} = {name!r} is not a registered {kind.value}; "
                f"allowed: {', '.join(component_names(kind))}"
            )
        params = tuple(sorted((p, option_value(ct.k(p), val)) for p, val in ct.data.items() if p != "name"))
        components.append(ComponentSpec(kind, name, params))
    q0 = None
    if t.has("q0"):
        raw = t.get("q0")
        if not (isinstance(raw, list) and len(raw) == 3):
            raise ConfigurationError(f"setup.q0 must be three numbers (theta, phi, gamma) [rad], got {raw!r}")
        q0 = (number("setup.q0[0]", raw[0]), number("setup.q0[1]", raw[1]), number("setup.q0[2]", raw[2]))
    kt = Table(t.get("kite", {}), "setup.kite")
    kite = tuple(
        sorted((n, number(kt.k(n), kt.get(n), rule="a finite number > 0")) for n in kt.data if kt.get(n) is not None)
    )
    for n, val in kite:
        if val <= 0:
            raise ConfigurationError(f"setup.kite.{n} must be a finite number > 0, got {val!r}")
    kt.done(("glide_ratio", "tether_length"))
    reel = number("setup.reel_rate", t.get("reel_rate", 0.0), rule="a finite number of m/s")
    dt_raw = t.get("dt")
    dt = None if dt_raw is None else number("setup.dt", dt_raw, rule="a finite number of seconds > 0")
    if dt is not None and dt <= 0:
        raise ConfigurationError(f"setup.dt must be a finite number of seconds > 0, got {dt_raw!r}")
    if reel != 0.0 and not t.has("path"):
        raise ConfigurationError("setup.reel_rate needs setup.path (a scenario keeps its own reel schedule)")
    t.done(("scenario", *(k.value for k in ComponentKind), "q0", "kite", "reel_rate", "dt"))
    return SetupSpec(scenario, tuple(components), q0, kite, reel, dt)


def _metrics(raw: Any) -> tuple[str, ...]:
    if raw is None:
        return DEFAULT_METRICS
    if not isinstance(raw, list) or not all(isinstance(m, str) for m in raw):
        raise ConfigurationError(f"metrics must be a list of metric names, got {raw!r}")
    bad = [m for m in raw if m not in METRICS]
    if bad:
        raise ConfigurationError(f"metrics: unknown metric(s) {bad}; allowed: {', '.join(METRICS)}")
    if len(set(raw)) != len(raw):
        raise ConfigurationError(f"metrics: each metric once, got {raw!r}")
    return tuple(raw)


def _controllers(raw_ctrl: Any, realistic: Options | None) -> tuple[ControllerSpec, ...]:
    """The ``[[controllers]]`` entries (a realistic spec without any flies the default controller)."""
    if realistic is not None and raw_ctrl is None:
        controllers: tuple[ControllerSpec, ...] = (default_controller(),)
    elif not isinstance(raw_ctrl, list) or not raw_ctrl:
        raise ConfigurationError(
            f"controllers must be a non-empty array of tables ([[controllers]] name = ...), got {raw_ctrl!r}"
        )
    else:
        entry = _controller if realistic is None else parse_controller
        controllers = tuple(entry(c, f"controllers[{i}]") for i, c in enumerate(raw_ctrl))
    labels = [c.label for c in controllers]
    if len(set(labels)) != len(labels):
        raise ConfigurationError(f"controllers: each name once (it labels the results), got {labels}")
    return controllers


def _variations(raw: Any, realistic: Options | None, setup: SetupSpec) -> tuple[Variation, ...]:
    """The ``[vary]`` table: one variation a target, the lists of one length, a path target only with a path."""
    vt = Table(raw, "vary")
    fields = field_names() if realistic is not None else None
    variations = tuple(parse_variation(n, vt.get(n), realistic=fields) for n in sorted(vt.data))
    if realistic is not None:
        for v in variations:
            check_variation(v)
    targets = [str(v.target) for v in variations]
    if len(set(targets)) != len(targets):
        raise ConfigurationError(f"vary: each target once, got {targets}")
    lists = {v.name: len(v.values) for v in variations if v.kind is VariationKind.LIST}
    if len(set(lists.values())) > 1:
        raise ConfigurationError(f"vary: the lists are zipped and must have one length, got {lists}")
    for v in variations:
        if v.target.kind is TargetKind.PATH and setup.component(ComponentKind.PATH) is None:
            raise ConfigurationError(f"vary.{v.name} sets {v.target} but the spec has no setup.path")
    return variations


def _duration(dur_raw: Any) -> float | None:
    """The top-level ``duration`` (``None`` where it is not given)."""
    duration = None
    if dur_raw is not None:
        duration = number("duration", dur_raw, rule=f"a finite number of seconds, 0 < S <= {MAX_DURATION:g}")
        if not 0 < duration <= MAX_DURATION:
            raise ConfigurationError(
                f"duration must be a finite number of seconds, 0 < S <= {MAX_DURATION:g}, got {dur_raw!r}"
            )
    return duration


def _convergence(raw: Any) -> tuple[float, float]:
    """The ``[convergence]`` table: ``tol`` (rad) and ``dwell`` (s)."""
    ct = Table(raw, "convergence")
    tol = number(ct.k("tol"), ct.get("tol", DEFAULT_TOL), rule="a finite number of rad > 0")
    dwell = number(ct.k("dwell"), ct.get("dwell", DEFAULT_DWELL), rule="a finite number of seconds >= 0")
    if tol <= 0:
        raise ConfigurationError(f"convergence.tol must be a finite number of rad > 0, got {tol!r}")
    if dwell < 0:
        raise ConfigurationError(f"convergence.dwell must be a finite number of seconds >= 0, got {dwell!r}")
    ct.done(("tol", "dwell"))
    return tol, dwell


def parse_spec(data: Mapping[str, Any], *, source: str = "") -> CampaignSpec:
    """Validate ``data`` (a parsed TOML document) into a :class:`CampaignSpec`.

    ``source`` is the spec's text, copied into the results directory; without it the text
    is written from ``data``.
    """
    t = Table(data, "")
    name = text("name", t.get("name"))
    description = text("description", t.get("description", ""), empty=True)
    realistic = parse_table(t.get("realistic"), "realistic") if t.has("realistic") else None
    controllers = _controllers(t.get("controllers"), realistic)
    if realistic is not None and t.has("setup"):
        raise ConfigurationError(
            "setup: a spec with [realistic] flies the realistic set-up; [setup] (a scenario's loop) is not allowed "
            "with it; allowed: the set-up's fields in [realistic]"
        )
    setup = _setup(t.get("setup", {}))
    variations = _variations(t.get("vary", {}), realistic, setup)
    samples = whole("samples", t.get("samples", 1), 1, MAX_RUNS)
    duration = _duration(t.get("duration"))
    series = t.get("series", False)
    if not isinstance(series, bool):
        raise ConfigurationError(f"series must be true or false, got {series!r}")
    seed = whole("seed", t.get("seed", 0), 0, 2**63 - 1)
    faults = FaultConfig.from_table(t.get("faults", {}), "faults")
    output = text("output", t.get("output", f"results/campaign-{name}"))
    metrics = _metrics(t.get("metrics"))
    tol, dwell = _convergence(t.get("convergence", {}))
    t.done(TOP_LEVEL_KEYS)
    if realistic is not None:
        _check_realistic(realistic, controllers, duration)
    spec = CampaignSpec(
        name=name,
        controllers=controllers,
        setup=setup,
        variations=variations,
        samples=samples,
        duration=duration,
        metrics=metrics,
        series=series,
        seed=seed,
        faults=faults,
        output=output,
        description=description,
        tol=tol,
        dwell=dwell,
        realistic=realistic,
        source=source or _text_of(data),
    )
    n = len(controllers) * points(spec)
    if n > MAX_RUNS:
        raise ConfigurationError(f"the spec plans {n} runs; at most {MAX_RUNS} are allowed")
    return spec


def _check_realistic(base: Options, controllers: tuple[ControllerSpec, ...], duration: float | None) -> None:
    """Refuse a realistic spec whose ``[realistic]`` table, with a controller entry's fields, is no valid set-up."""
    if duration is not None and "duration" in dict(base):
        raise ConfigurationError("duration and realistic.duration both give the run's length; allowed: one of them")
    for c in controllers:
        try:
            setup_of(base, c, {}, seed=0, duration=duration)
        except ConfigurationError as exc:
            where = "realistic" if not c.options else f"realistic with controllers[{c.label}].realistic"
            raise ConfigurationError(f"{where}: {exc}") from None


def _text_of(data: Mapping[str, Any]) -> str:
    """``data`` written as TOML ("" if a value cannot be written; the manifest records the spec anyway)."""
    from .tomlwrite import dumps

    try:
        return dumps(data)
    except ConfigurationError:
        return ""


def points(spec: CampaignSpec) -> int:
    """Number of (condition, sample) points per controller."""
    n = spec.samples
    lists = [len(v.values) for v in spec.variations if v.kind is VariationKind.LIST]
    if lists:
        n *= lists[0]
    for v in spec.variations:
        if v.kind is VariationKind.GRID:
            n *= len(v.values)
    return n


def load_spec(path: str | FsPath) -> CampaignSpec:
    """Read and validate the TOML campaign spec at ``path``."""
    p = FsPath(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigurationError(f"cannot read the campaign spec {str(p)!r}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"campaign spec {str(p)!r} is not valid TOML: {exc}") from None
    return parse_spec(data, source=text)
