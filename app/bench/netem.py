"""Network conditions for the tests and the bench (not part of the product): a TCP forwarder that
delays every byte by a one-way delay with jitter, in both directions, and can pause (an outage),
put between a console's Zenoh session and a robot side's endpoint.

    proxy = DelayProxy("127.0.0.1:7448", delay_s=0.010, jitter_s=0.005)
    … connect the console to proxy.endpoint …
    proxy.pause(0.3)      # nothing goes through for 300 ms (held, then delivered: TCP)
    proxy.close()

Each chunk read from one side is written to the other at max(previous release, arrival + delay +
U(−jitter, +jitter)): jitter never reorders bytes (TCP would not), so a burst after a slow chunk
goes out together, as through a real queue. Runs its own asyncio loop in a daemon thread.
"""

from __future__ import annotations

import asyncio
import random
import threading
import time


class DelayProxy:
    """Listen on 127.0.0.1 (a free port: `endpoint`), forward to `target` ("host:port")."""

    def __init__(self, target: str, *, delay_s: float = 0.0, jitter_s: float = 0.0, seed: int = 0):
        if not 0.0 <= jitter_s <= delay_s <= 10.0:
            raise ValueError(f"need 0 ≤ jitter_s ≤ delay_s ≤ 10 s, got {delay_s}, {jitter_s}")
        host, _, port = target.rpartition(":")
        self._target = (host, int(port))
        self.delay_s, self.jitter_s = float(delay_s), float(jitter_s)
        self._random = random.Random(seed)
        self._paused_until = 0.0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ductbot-netem", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError("the delay proxy did not start")
        self.endpoint = f"tcp/127.0.0.1:{self.port}"

    def pause(self, seconds: float) -> None:
        """Hold everything for `seconds` from now (an outage; then it is delivered)."""
        self._paused_until = time.monotonic() + seconds

    def close(self) -> None:
        """Stop accepting, cancel every connection's pumps and wait for them, then stop."""
        if self._loop.is_closed():
            return
        try:
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(timeout=5.0)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5.0)

    async def _shutdown(self) -> None:
        self._server.close()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    # ------------------------------------------------------------------ the loop
    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        start = asyncio.start_server(self._accept, "127.0.0.1", 0)
        self._server = self._loop.run_until_complete(start)
        self.port = self._server.sockets[0].getsockname()[1]
        self._ready.set()
        try:
            self._loop.run_forever()
        finally:
            self._loop.close()

    async def _accept(self, reader, writer) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*self._target)
        except OSError:
            writer.close()
            return
        try:
            await asyncio.gather(
                self._pump(reader, up_writer), self._pump(up_reader, writer), return_exceptions=True
            )
        except asyncio.CancelledError:  # close(): end quietly (streams asks a cancelled
            pass  # connection task for its exception, which raises)

    async def _pump(self, source, sink) -> None:
        queue: asyncio.Queue = asyncio.Queue()
        sender = asyncio.ensure_future(self._send(queue, sink))
        last_release = 0.0
        try:
            while data := await source.read(65536):
                jitter = self._random.uniform(-self.jitter_s, self.jitter_s)
                last_release = max(last_release, time.monotonic() + self.delay_s + jitter)
                queue.put_nowait((last_release, data))
        finally:
            queue.put_nowait((0.0, b""))
            try:
                await sender
            finally:
                sink.close()

    async def _send(self, queue, sink) -> None:
        while True:
            release, data = await queue.get()
            if not data:
                return
            while (wait := max(release, self._paused_until) - time.monotonic()) > 0:
                await asyncio.sleep(wait)
            sink.write(data)
            await sink.drain()
