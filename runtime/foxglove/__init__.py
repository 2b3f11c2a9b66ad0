"""Foxglove: what a site looks like to Foxglove, in a recording and in the live view.

``schema`` turns the bus messages into JSON Schemas Foxglove reads; ``scene`` and ``tf`` draw
the site (regions, walls, robots, their frames); ``feed`` logs all of it on Foxglove channels;
``server`` is the live view (``mrta foxglove``, ``mrta run --foxglove``) and ``bridge`` lets
it speak both WebSocket subprotocols; ``layout`` generates the panel layout for a world.
Recordings themselves are ``mrta.runtime.recording``.
"""
