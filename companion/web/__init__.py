"""The operator's live page (``--web HOST:PORT``): an adapter around the service's Bus.

* :mod:`.server` - :class:`~companion.web.server.WebServer`: uvicorn on the service's event loop, a task of
  its TaskGroup, fed by one Bus subscription.
* :mod:`.app` - the Starlette app: the page, one WebSocket of snapshots, the operator hook (pause, resume).
* :mod:`.state` - :class:`~companion.web.state.LiveState`: the latest state of every topic, bounded.
* :mod:`.extras` - the page's extra Bus topics (``network/links``, ``service/health``, ``truth/score``).
* ``static/`` - the page itself (plain JS and a canvas map on a local km grid; nothing from a CDN).
"""
