"""gcs: a ground station that flies a team of drones in formation with
cooperative differential-game control.

Layers (dependencies point down only):

* numerical core, pure numpy/scipy, no I/O: :mod:`gcs.model`, :mod:`gcs.team`,
  :mod:`gcs.path`, :mod:`gcs.lq`, :mod:`gcs.solvers`, :mod:`gcs.protection`,
  :mod:`gcs.strategy`, :mod:`gcs.sim.simulate`, :mod:`gcs.metrics`;
* files: :mod:`gcs.mission` (YAML schema), :mod:`gcs.sim.results`, :mod:`gcs.sim.plots`,
  :mod:`gcs.studies.paper`;
* vehicles: :mod:`gcs.mavlink` (link, frames, profiles, tlog), :mod:`gcs.mock`;
* the station: :mod:`gcs.station`;
* the command line: :mod:`gcs.cli.main`.
"""

__version__ = "0.1.0"
