"""The ground station: the flight's phases (flight.py) and the values they hand on
(phases.py), the command tick loop (ticks.py), the planner worker, the failsafes
(watch.py, landing.py), the journal and status, the report and summary."""
