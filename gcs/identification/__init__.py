"""System identification of the per-drone model from flight logs (``gcs identify``).

* :mod:`.fit`: the pure fits (first-order lag plus dead time, heading loop, thrust map);
* :mod:`.logdata`: a decoded tlog's per-vehicle commands and response on one clock;
* :mod:`.vehicle`: all fits of one vehicle;
* :mod:`.excite`: the short excitation mission derived from a mission;
* :mod:`.report`: the table, the mission-file block and its merge into a mission;
* :mod:`.plots`: measured against simulated response (PNG).
"""
