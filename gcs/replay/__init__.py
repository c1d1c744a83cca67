"""Replay of logged flights (``gcs replay``): read a .tlog (ours, MAVProxy's or
QGroundControl's), rebuild what the station measured and commanded at its command
ticks, report it as ``gcs sim`` reports a run, re-run it through the controller with
the same or other parameters, and re-broadcast it to another ground station.

Modules, one job each:

* :mod:`gcs.replay.framing` -- the records of a log, damaged-log handling (resync,
  skipped regions with byte offsets);
* :mod:`gcs.replay.decode` -- vectorized decoding into per-type, per-vehicle series;
* :mod:`gcs.replay.states` -- command ticks and the measured team state in the mission frame;
* :mod:`gcs.replay.rerun` -- identification of the measurements and the re-run;
* :mod:`gcs.replay.report` -- figures, plots and the summary table;
* :mod:`gcs.replay.broadcast` -- streaming the vehicles' packets with their timing.
"""
