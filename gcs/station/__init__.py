"""The ground station: asyncio core, planner worker, command streamer, failsafes, status."""
