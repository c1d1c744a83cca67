"""The mock vehicle's parameters (PARAM_* protocol), one table per imitated autopilot.

* :mod:`.store`: :class:`ParamDef`, :class:`ParamTable`, the live :class:`ParamStore`
  (protocol answers, the parameter file) and the vehicle :class:`Settings` they drive;
* :mod:`.px4`, :mod:`.ardupilot`: the tables (data only).
"""

from __future__ import annotations

from .store import Answer, ParamDef, ParamFileError, ParamStore, ParamTable, Settings


def table_for(autopilot: str) -> ParamTable:
    """The parameter table of personality ``autopilot`` ("px4" or "ardupilot")."""
    if autopilot == "px4":
        from .px4 import TABLE
    elif autopilot == "ardupilot":
        from .ardupilot import TABLE
    else:
        raise ValueError(f"no parameter table for {autopilot!r}")
    return TABLE


__all__ = ["Answer", "ParamDef", "ParamFileError", "ParamStore", "ParamTable", "Settings", "table_for"]
