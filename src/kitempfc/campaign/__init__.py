"""Campaigns: many seeded closed-loop runs from a TOML spec, on a local pool or a Dask cluster, into Parquet.

* :mod:`.spec` -- the specification (:func:`load_spec`, :class:`CampaignSpec`), with
  :mod:`.variations` (the varied quantities), :mod:`.realistic` (the ``[realistic]`` table: the
  realistic set-up's fields as TOML values) and :mod:`.tomlwrite` (specs written as TOML);
* :mod:`.components` -- the registry of set-up components (:func:`register_component`);
* :mod:`.controllers` -- the registry of controllers (:func:`register_controller`);
* :mod:`.faults` -- fault injection (faulty sensor, holding estimator, one-iteration solver);
* :mod:`.metrics` -- the per-run metrics;
* :mod:`.plan` -- the planned runs and their seeds (:func:`plan_runs`);
* :mod:`.execute` -- one run: described, built, flown, measured; failures recorded;
* :mod:`.runner` -- the runs on the local pool or a Dask cluster, into the store (:func:`run_campaign`);
* :mod:`.store` -- the Parquet store (:func:`read_results`, :func:`read_series`);
* :mod:`.cli` -- ``kitempfc campaign``.

See ``docs/campaigns.md``.
"""

from __future__ import annotations

from .components import BuildContext, ComponentKind, register_component
from .controllers import ControllerSetup, register_controller
from .faults import FaultConfig
from .runner import CampaignRun, PlannedRun, plan_runs, run_campaign
from .spec import CampaignSpec, load_spec, parse_spec
from .store import read_results, read_series

__all__ = [
    "BuildContext",
    "CampaignRun",
    "CampaignSpec",
    "ComponentKind",
    "ControllerSetup",
    "FaultConfig",
    "PlannedRun",
    "load_spec",
    "parse_spec",
    "plan_runs",
    "read_results",
    "read_series",
    "register_component",
    "register_controller",
    "run_campaign",
]
