"""Log import: third-party and real vehicle logs mapped onto the data contract.

``read_log`` reads a file (CSV, Parquet, MAT, MDF4, ROS 1 and ROS 2 bags), ``load_map`` a
channel map, and ``import_logs`` turns logs into a :class:`vehicle.simulate.Dataset` at 200 Hz
with the plausibility warnings that belong in the report. Units: :mod:`study.logs.units`.
"""

from study.logs.channel_map import ChannelMap, ColumnSpec, load_map, map_from_mapping
from study.logs.errors import LogError, LogWarning
from study.logs.importer import LogImport, import_logs
from study.logs.readers import RawLog, read_log
from study.logs.units import UNITS, UnitError

__all__ = ["UNITS", "ChannelMap", "ColumnSpec", "LogError", "LogImport", "LogWarning",
           "RawLog", "UnitError", "import_logs", "load_map", "map_from_mapping", "read_log"]
