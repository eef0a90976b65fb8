"""The live view: the run's messages, as they are recorded, on a Foxglove WebSocket server (``--live``).

The server is the official Foxglove SDK's (``foxglove-sdk``), on its own :class:`foxglove.Context`, so that only
what this module logs reaches it. It is read-only: it advertises no capability (no client publish, services,
parameters, playback or time control), so the SDK refuses anything a viewer sends; the listener here counts
and logs such attempts, and never acts on them.

The recorder's writer thread calls :meth:`LiveView.publish` with each message's JSON bytes after writing it to
the file (the loop hands each message over once, to the recorder, and never waits on a viewer). The SDK keeps a
bounded queue per viewer and drops the oldest messages when a viewer does not keep up, so a slow or vanished
viewer costs the writer nothing more than a full queue. Messages written once (the transform tree, the plan)
are sent again to a viewer that subscribes after them.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
from dataclasses import dataclass
from typing import Any

from asvops.errors import InputError
from asvops.recording import topics as T

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
LATCHED = frozenset({T.TF_STATIC, T.MAP_PLAN, T.RUN_PLAN})
"""Topics written once (or at a re-plan) whose last message a newly subscribed viewer is sent."""
BACKLOG = 1024
"""Messages queued per viewer before the oldest are dropped (about a second of a run's messages)."""
INSTALL_HINT = "the live view needs the Foxglove SDK: python3 -m pip install foxglove-sdk"


@dataclass(frozen=True)
class LiveAddress:
    """Where the live view listens: ``host`` (an address or name) and ``port`` (0: any free port)."""

    host: str
    port: int

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    def __str__(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def parse_address(text: str) -> LiveAddress:
    """``PORT``, ``HOST:PORT`` or ``[IPV6]:PORT`` → :class:`LiveAddress` (host 127.0.0.1 when left out).

    Raises:
        InputError: not one of those forms, or the port is not 0..65535.
    """
    s = str(text).strip()
    host, port = "127.0.0.1", s
    if s.startswith("["):
        end = s.find("]")
        if end < 0 or s[end + 1:end + 2] != ":":
            raise InputError(f"--live {text!r}: expected [IPV6]:PORT")
        host, port = s[1:end], s[end + 2:]
    elif ":" in s:
        host, _, port = s.rpartition(":")
        if ":" in host:
            raise InputError(f"--live {text!r}: write an IPv6 address in brackets, e.g. [::1]:{port}")
    if not host:
        raise InputError(f"--live {text!r}: the host before ':' is empty")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"--live {text!r}: expected PORT or HOST:PORT with a port 0..65535, got port {port!r}")
    return LiveAddress(host, int(port))


def is_loopback(host: str) -> bool:
    """Whether ``host`` is (or, as a name, resolves only to) a loopback address."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    addresses = {info[4][0].split("%")[0] for info in infos}
    return bool(addresses) and all(ipaddress.ip_address(a).is_loopback for a in addresses)


class _Listener:
    """The server's callbacks: subscriptions (to re-send latched topics) and refusals of anything sent in."""

    def __init__(self, view: LiveView) -> None:
        self._view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._view._subscribed(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        self._view._refused("advertise", client)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        self._view._refused("message", client)


class LiveView:
    """A running live-view server (see the module docstring). ``start`` binds it; ``publish`` is called by the
    recorder's writer thread; ``close`` stops it. ``url`` is where a viewer connects."""

    def __init__(self, address: LiveAddress, *, name: str = "asvops") -> None:
        try:
            import foxglove
        except ImportError:
            raise InputError(INSTALL_HINT) from None
        self._fox = foxglove
        self.address = address
        self._context = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._latched: dict[str, tuple[bytes, int]] = {}
        self._resend: set[str] = set()
        self._lock = threading.Lock()
        self.refused = 0
        try:
            self._server = foxglove.start_server(name=name, host=address.host, port=address.port,
                                                 capabilities=[], supported_encodings=[], context=self._context,
                                                 server_listener=_Listener(self), message_backlog_size=BACKLOG)
        except Exception as exc:  # the SDK raises its own error type for a port in use or a bad host
            raise InputError(f"--live {address}: cannot listen there: {exc}") from None
        self.port = int(self._server.port)

    @property
    def url(self) -> str:
        host = f"[{self.address.host}]" if ":" in self.address.host else self.address.host
        return f"ws://{host}:{self.port}"

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One recorded message (its JSON bytes) to every viewer subscribed to ``topic``; never blocks."""
        ch = self._channels.get(topic)
        if ch is None:
            schema = T.schema_for_topic(topic)
            if schema is None:
                return
            ch = self._channels[topic] = self._fox.Channel(
                topic, schema=self._fox.Schema(name=schema, encoding=T.SCHEMA_ENCODING, data=T.schema_bytes(schema)),
                message_encoding=T.MESSAGE_ENCODING, context=self._context)
        if topic in LATCHED:
            self._latched[topic] = (data, log_time_ns)
        if self._resend:
            with self._lock:
                again, self._resend = self._resend, set()
            for t in again:
                if t != topic and t in self._latched:
                    d, lt = self._latched[t]
                    self._channels[t].log(d, log_time=lt)
        ch.log(data, log_time=log_time_ns)

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop serving. The SDK's stop waits for every viewer's connection to close, and one that stopped reading
        (a laptop gone to sleep) holds it until its connection times out, most of a minute after the run ended:
        the wait is cut at ``timeout_s`` and the stop goes on behind (it ends with the process)."""

        def stop() -> None:
            try:
                self._server.stop()
            except Exception as exc:  # noqa: BLE001 - stopping a server that is going away must not raise
                log.debug("stopping the live view: %s", exc)

        stopping = threading.Thread(target=stop, name="live-view-stop", daemon=True)
        stopping.start()
        stopping.join(timeout_s)
        if stopping.is_alive():
            log.warning("live view: a viewer has not closed its connection within %.0f s; not waiting for it",
                        timeout_s)

    # -- the listener's side (the SDK's threads) ---------------------------------------------------------------
    def _subscribed(self, topic: str) -> None:
        if topic in LATCHED:
            with self._lock:
                self._resend.add(topic)

    def _refused(self, what: str, client: Any) -> None:
        self.refused += 1
        log.warning("live view: viewer %s tried to send (%s); the live view is read-only and ignores it",
                    getattr(client, "id", "?"), what)
