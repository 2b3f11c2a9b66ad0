"""Both Foxglove WebSocket subprotocols on one port: ``foxglove.sdk.v1`` and ``foxglove.websocket.v1``.

The Foxglove SDK's server speaks only ``foxglove.sdk.v1`` and answers any other offer
with HTTP 400; older Foxglove Studio, Lichtblick (the open-source fork) and
``@foxglove/ws-protocol``'s client offer ``foxglove.websocket.v1``. The two are the same
protocol under two names (Foxglove's stated position, and what Lichtblick does by adding
the new name beside the old), so the bridge accepts either on the public address and
relays every frame, unchanged, both ways to the SDK server on a private loopback port.
One connection upstream per client: subscriptions, client channels and their
messages stay the client's own.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
UPSTREAM = "foxglove.sdk.v1"

log = logging.getLogger("mrta.foxglove")


class SubprotocolBridge:
    """A WebSocket server on ``host:port`` (0: any free port) relaying to ``upstream`` (``ws://…``)."""

    port: int  # the one it listens on

    def __init__(self, host: str, port: int, upstream: str) -> None:
        self.upstream = upstream
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._server: Any = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, args=(host, port), name="foxglove-bridge", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        if self._server is None:
            raise OSError("the Foxglove bridge did not start within 10 s")
        self.port = int(self._server.sockets[0].getsockname()[1])

    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve(host, port))
        finally:
            self._loop.close()

    async def _serve(self, host: str, port: int) -> None:
        from websockets.asyncio.server import serve
        from websockets.typing import Subprotocol

        self._stop = asyncio.Event()
        try:
            self._server = await serve(
                self._relay,
                host,
                port,
                subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                max_size=None,
                compression=None,
            )
        except BaseException as exc:  # a port in use: the caller says what to do
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        await self._stop.wait()
        self._server.close()
        await self._server.wait_closed()

    async def _relay(self, client: Any) -> None:
        from websockets.asyncio.client import connect
        from websockets.typing import Subprotocol

        try:
            offer = [Subprotocol(UPSTREAM)]
            async with connect(self.upstream, subprotocols=offer, max_size=None, compression=None) as up:
                _done, pending = await asyncio.wait(
                    [asyncio.create_task(_pump(client, up)), asyncio.create_task(_pump(up, client))],
                    return_when=asyncio.FIRST_COMPLETED,
                )
                for task in pending:
                    task.cancel()
        except OSError as exc:
            log.warning("the Foxglove bridge cannot reach the live view at %s: %s", self.upstream, exc)

    def close(self) -> None:
        if self._stop is not None and not self._loop.is_closed():
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=5.0)


async def _pump(source: Any, sink: Any) -> None:
    from websockets.exceptions import ConnectionClosed

    with contextlib.suppress(ConnectionClosed):
        async for frame in source:
            await sink.send(frame)
