"""The operator's live page (``--web HOST:PORT``): an adapter around the service's Bus.

* :mod:`.server` - :class:`~companion.web.server.WebServer`: uvicorn on the service's event loop, a task of
  its TaskGroup, fed by one Bus subscription.
* :mod:`.app` - the Starlette app: the page, one WebSocket of snapshots, the operator hook (pause, resume).
* :mod:`.state` - :class:`~companion.web.state.LiveState`: the latest state of every topic, bounded.
* :mod:`.extras` - the page's extra Bus topics (``network/links``, ``service/health``, ``truth/score``).
* :mod:`.replay` - ``companion replay [--tlog FILE] --web``: an offline replay paced in the page.
* :mod:`.tiles` - the optional map tiles of the profile's ``web.tile_url`` (checked; the page's CSP).
* :mod:`.browser` - a headless chromium kept on the page (``companion bench ingest --browser PATH``).
* ``static/`` - the page itself (plain JS and a canvas map on a local km grid; nothing from a CDN; map
  tiles only from the profile's own tile server, when it names one).
"""
