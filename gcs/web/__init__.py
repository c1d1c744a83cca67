"""The operator's web view: a live page of the formation (``gcs fly --web``) and of a
logged flight (``gcs replay LOG --web``).

* :mod:`gcs.web.state` -- the page's JSON (layout, frames) from plain values (pure);
* :mod:`gcs.web.server` -- HTTP and WebSocket (aiohttp) in the caller's asyncio loop;
* :mod:`gcs.web.live` -- the publisher that reads the station, and ``fly --web``;
* :mod:`gcs.web.replay` -- frames from a replayed log;
* ``static/`` -- the page (HTML, CSS and a small hand-written JS file), package data.
"""
