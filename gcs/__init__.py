"""gcs: a ground station that flies a team of drones in formation with
cooperative differential-game control.

Layers (dependencies point down only; tests/test_imports.py checks it):

* numerical core, directly in gcs/, pure numpy/scipy, no I/O: :mod:`gcs.model`,
  :mod:`gcs.team`, :mod:`gcs.path`, :mod:`gcs.lq`, :mod:`gcs.games`,
  :mod:`gcs.protection`, :mod:`gcs.strategy`, :mod:`gcs.planning`, :mod:`gcs.metrics`,
  and :mod:`gcs.mission` (the YAML schema);
* offline simulation: :mod:`gcs.sim`; the paper's studies on it: :mod:`gcs.studies`;
* vehicles: :mod:`gcs.mavlink` (link, frames, profiles, tlog), then :mod:`gcs.mock`;
* the station: :mod:`gcs.station`; then :mod:`gcs.replay`, :mod:`gcs.identification`
  and the web view :mod:`gcs.web`;
* the command line: :mod:`gcs.cli`.
"""

__version__ = "0.1.0"
