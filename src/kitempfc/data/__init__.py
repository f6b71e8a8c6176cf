"""Flight data: the loader of the Kitepower V3 data set (8 October 2019) and the identification of the model's laws.

``load_cycle`` / ``load_flight`` map the data set's per-cycle CSV files to the library's
conventions (see ``docs/flight-data.md``); ``sample_path()`` is the trimmed two-cycle sample
shipped with the library (CC BY 4.0, attribution in its ``SOURCE.md``).
"""

from .loader import (
    G0,
    REQUIRED_COLUMNS,
    DataQuality,
    Flight,
    FlightCycle,
    FlightPhase,
    MappingCheck,
    check_mapping,
    load_cycle,
    load_flight,
    sample_path,
)

__all__ = [
    "G0",
    "REQUIRED_COLUMNS",
    "DataQuality",
    "Flight",
    "FlightCycle",
    "FlightPhase",
    "MappingCheck",
    "check_mapping",
    "load_cycle",
    "load_flight",
    "sample_path",
]
