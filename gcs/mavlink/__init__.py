"""MAVLink side of the station: links, routing, telemetry, commands, autopilot
profiles, frame conversions and flight logs (tlog)."""
