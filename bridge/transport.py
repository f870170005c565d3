"""Byte transports for MAVLink: an in-memory pair for lockstep runs, and pymavlink connections
(UDP, TCP, serial) for real time and real autopilots.

A transport moves raw bytes only; framing and parsing are bridge/mavlink.py's. `recv()` never
blocks: it returns what has arrived (one item per datagram or read, possibly none).

Connection strings are pymavlink's (`udpin:HOST:PORT`, `udpout:HOST:PORT`, `udp:HOST:PORT`
(= udpin), `tcp:HOST:PORT`, `tcpin:HOST:PORT`, a serial device `/dev/ttyUSB0[,BAUD]`); an empty
host binds or sends to the loopback interface (127.0.0.1), never to every interface by default.
pymavlink's `mavlink_connection` opens the device; this module then reads and writes the raw
bytes. The receive buffer of a socket is enlarged (a burst into a default buffer loses datagrams,
FACTS.md).
"""

from __future__ import annotations

import errno
import logging
import socket
from collections import deque
from typing import Protocol

from bridge.mavlink import mavutil

log = logging.getLogger(__name__)

DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024
LOOPBACK = "127.0.0.1"
_MAX_READS_PER_RECV = 4096
_STREAM_READ_BYTES = 65536
_UDP_SCHEMES = ("udpin", "udpout", "udp", "udpbcast")
_TCP_SCHEMES = ("tcp", "tcpin")
_URL_HELP = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
    "or a serial device such as /dev/ttyUSB0[,BAUD]"
)


class TransportError(RuntimeError):
    """A connection that cannot be opened or used; names the connection string and the reason."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"cannot open MAVLink connection {url!r}: {reason}")
        self.url = url
        self.reason = reason


class Transport(Protocol):
    """Raw MAVLink bytes in and out, never blocking."""

    def send(self, data: bytes) -> None: ...

    def recv(self) -> list[bytes]: ...

    def close(self) -> None: ...


# --- in memory ---------------------------------------------------------------------------------


class MemoryTransport:
    """One end of an in-memory link: what one end sends, the other receives, in order, whole.

    Deterministic and clock-free (lockstep runs). Sending after either end closed drops the bytes.
    """

    def __init__(self) -> None:
        self._inbox: deque[bytes] = deque()
        self.peer: MemoryTransport | None = None
        self.closed = False
        self.bytes_sent = 0
        self.bytes_received = 0

    def send(self, data: bytes) -> None:
        if self.closed or self.peer is None or self.peer.closed:
            return
        chunk = bytes(data)
        self.bytes_sent += len(chunk)
        self.peer._inbox.append(chunk)

    def recv(self) -> list[bytes]:
        out = list(self._inbox)
        self._inbox.clear()
        self.bytes_received += sum(len(c) for c in out)
        return out

    def close(self) -> None:
        self.closed = True
        self._inbox.clear()


def memory_pair() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory ends (a, b): a.send -> b.recv and b.send -> a.recv."""
    a, b = MemoryTransport(), MemoryTransport()
    a.peer, b.peer = b, a
    return a, b


# --- pymavlink connections ---------------------------------------------------------------------


def normalise_url(url: str) -> tuple[str, str]:
    """(kind, url) of a connection string, kind in {'udp', 'tcp', 'serial'}, with an empty host
    replaced by 127.0.0.1. TransportError naming the string if it is not one of the known forms."""
    text = url.strip()
    scheme, sep, rest = text.partition(":")
    if sep and scheme in _UDP_SCHEMES + _TCP_SCHEMES:
        host, sep2, port_text = rest.rpartition(":")
        if not sep2:
            raise TransportError(url, f"missing port; {_URL_HELP}")
        try:
            port = int(port_text)
        except ValueError:
            raise TransportError(url, f"port {port_text!r} is not a number") from None
        low = 0 if scheme in ("udpin", "udp", "tcpin") else 1
        if not low <= port <= 65535:
            raise TransportError(url, f"port {port} out of range [{low}, 65535]")
        if ":" in host:
            raise TransportError(url, f"host {host!r} is not an IPv4 address or name")
        host = host or LOOPBACK
        kind = "udp" if scheme in _UDP_SCHEMES else "tcp"
        return kind, f"{scheme}:{host}:{port}"
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        return "serial", text
    raise TransportError(url, f"unsupported connection string; {_URL_HELP}")


def _check_bindable(url: str, scheme: str, host: str, port: int) -> None:
    """Refuse a listening address already in use. pymavlink binds UDP with SO_REUSEADDR, which on
    Linux lets a second socket share the port silently; probe without it first."""
    kind = socket.SOCK_DGRAM if scheme in ("udpin", "udp") else socket.SOCK_STREAM
    probe = socket.socket(socket.AF_INET, kind)
    try:
        probe.bind((host, port))
    except OSError as exc:
        reason = (
            f"address {host}:{port} already in use"
            if exc.errno == errno.EADDRINUSE
            else f"cannot bind {host}:{port}: {exc.strerror or exc}"
        )
        raise TransportError(url, reason) from None
    finally:
        probe.close()


def _enlarge_rcvbuf(sock: socket.socket, rcvbuf_bytes: int) -> int:
    """Ask for `rcvbuf_bytes` of receive buffer (forcing past rmem_max where allowed); returns
    what the kernel granted (Linux reports twice the usable size)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        if sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < rcvbuf_bytes and hasattr(
            socket, "SO_RCVBUFFORCE"
        ):
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUFFORCE, rcvbuf_bytes)
            except OSError:
                pass
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError as exc:
        log.warning("could not enlarge the receive buffer: %s", exc)
        return -1


class ConnectionTransport:
    """A pymavlink connection used as a byte pipe. Open with `open_transport(url)`.

    UDP `udpin` answers whoever sent to it (pymavlink keeps the peers); `udpout` sends to the given
    address and receives the replies on its own (ephemeral) port.
    """

    def __init__(self, url: str, kind: str, conn, rcvbuf_bytes: int) -> None:
        self.url = url
        self.kind = kind
        self._conn = conn
        self.rcvbuf_bytes = rcvbuf_bytes
        self.closed = False
        self.bytes_sent = 0
        self.bytes_received = 0

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of the local socket, None for serial or an unaccepted tcpin."""
        sock = getattr(self._conn, "listen", None) or getattr(self._conn, "port", None)
        if isinstance(sock, socket.socket):
            return sock.getsockname()
        return None

    def send(self, data: bytes) -> None:
        if self.closed:
            return
        chunk = bytes(data)
        self.bytes_sent += len(chunk)
        if self.kind == "tcp":
            sock = self._conn.port
            if sock is None:
                return
            try:
                sock.sendall(chunk)
            except OSError as exc:  # a peer that went away: drop, as UDP would
                log.debug("tcp send to %s failed: %s", self.url, exc)
            return
        self._conn.write(chunk)

    def recv(self) -> list[bytes]:
        if self.closed:
            return []
        out: list[bytes] = []
        for _ in range(_MAX_READS_PER_RECV):
            chunk = self._read_once()
            if not chunk:
                break
            out.append(bytes(chunk))
        self.bytes_received += sum(len(c) for c in out)
        return out

    def _read_once(self) -> bytes:
        if self.kind == "udp":
            try:
                return self._conn.recv()
            except OSError as exc:
                log.debug("udp receive on %s: %s", self.url, exc)
                return b""
        if self.kind == "tcp":
            if getattr(self._conn, "listen", None) is not None and self._conn.port is None:
                return self._conn.recv(_STREAM_READ_BYTES)  # accepts a client, reads if any
            sock = self._conn.port
            if sock is None:
                return b""
            try:
                return sock.recv(_STREAM_READ_BYTES)
            except BlockingIOError:
                return b""
            except OSError as exc:
                log.debug("tcp receive on %s: %s", self.url, exc)
                return b""
        return self._conn.recv(_STREAM_READ_BYTES)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self._conn.close()
            except OSError:
                pass


def open_transport(
    url: str,
    *,
    rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
    source_system: int = 255,
    source_component: int = 0,
) -> ConnectionTransport:
    """Open a pymavlink connection string as a transport; TransportError naming the string and
    the reason (malformed, address in use, connection refused, no serial support) otherwise.

    `source_system` / `source_component` only name pymavlink's own (unused) encoder.
    """
    kind, norm = normalise_url(url)
    scheme = norm.split(":", 1)[0]
    if scheme in ("udpin", "udp", "tcpin"):
        _, host, port = norm.split(":")
        _check_bindable(url, scheme, host, int(port))
    if kind == "serial":
        try:
            import serial  # noqa: F401  # pyserial, which pymavlink needs for serial ports
        except ImportError:
            raise TransportError(url, "serial ports need the pyserial package") from None
    try:
        conn = mavutil.mavlink_connection(
            norm,
            source_system=source_system,
            source_component=source_component,
            retries=0,
            autoreconnect=False,
        )
    except Exception as exc:  # noqa: BLE001 - pymavlink raises anything from OSError to ValueError
        reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise TransportError(url, reason) from None
    sock = getattr(conn, "listen", None) or getattr(conn, "port", None)
    granted = _enlarge_rcvbuf(sock, rcvbuf_bytes) if isinstance(sock, socket.socket) else -1
    log.info("opened %s (receive buffer %d bytes)", norm, granted)
    return ConnectionTransport(norm, kind, conn, granted)
