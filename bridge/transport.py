"""Byte transports for MAVLink: an in-memory pair for lockstep runs, and pymavlink connections
(UDP, TCP, serial) for real time and real autopilots.

A transport moves raw bytes only; framing and parsing are bridge/mavlink.py's. `recv()` never
blocks: it returns what has arrived (one item per datagram or read, possibly none). A transport
whose items are whole datagrams (UDP, in memory) says so with `datagrams = True`: its items are
then parsed one by one (a frame cut short in one datagram does not run into the next).

A UDP connection talks to one peer: `udpout` to its destination, `udpin` to the first address
a whole MAVLink frame came from (or the one `bind_peer` names). Datagrams from any other address
are counted (`foreign_datagrams`) and dropped, and nothing is sent to anyone else, so a local
program that sends a byte to the port is neither heard nor sent the setpoints. A caller that
judges who else talks to the port (bridge/link.py: a second vehicle with its vehicle's system id,
or its vehicle restarted on a new port) is handed each foreign datagram (`on_foreign`) and
checks it itself: the transport reads no header byte of it.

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
from collections.abc import Callable
from typing import Protocol

from bridge.mavlink import mavutil, starts_with_frame

log = logging.getLogger(__name__)

DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024
LOOPBACK = "127.0.0.1"
_MAX_READS_PER_RECV = 4096
_UDP_MAX_BYTES = 65535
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
    """Raw MAVLink bytes in and out, never blocking. (Optional: `datagrams`, True when each item
    of `recv()` is a whole datagram; see `carries_datagrams`.)"""

    def send(self, data: bytes) -> None: ...

    def recv(self) -> list[bytes]: ...

    def close(self) -> None: ...


# --- in memory ---------------------------------------------------------------------------------


class MemoryTransport:
    """One end of an in-memory link: what one end sends, the other receives, in order, whole.

    Deterministic and clock-free (lockstep runs). Sending after either end closed drops the bytes.
    """

    datagrams = True  # each send arrives as one item, whole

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


def wrapped_attr(transport, name: str, default=None):
    """`transport.name`, or that of the transport it wraps (`inner`, as sitl/faults.py's
    FaultyTransport does), and so on; `default` if none has it."""
    seen = 0
    while transport is not None and seen < 16:
        value = getattr(transport, name, None)
        if value is not None:
            return value
        transport = getattr(transport, "inner", None)
        seen += 1
    return default


def carries_datagrams(transport) -> bool:
    """True if each item `transport.recv()` returns is one whole datagram (UDP, in memory), so
    that a parser should take each on its own; False for byte streams (serial, TCP)."""
    return bool(wrapped_attr(transport, "datagrams", False))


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
    if not text:
        raise TransportError(url, f"empty connection string; {_URL_HELP}")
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


def _check_resolves(url: str, host: str, port: int) -> None:
    """Refuse a destination whose host name does not resolve: pymavlink would otherwise look it
    up again on every send, failing each time, and the link would never carry anything."""
    try:
        socket.getaddrinfo(host, port, socket.AF_INET)
    except (OSError, UnicodeError) as exc:
        raise TransportError(url, f"host {host!r} does not resolve: {exc}") from None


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

    UDP `udpout` sends to the given address and takes only its replies (on its own ephemeral
    port). UDP `udpin` is bound to one peer: the source of the first datagram that begins with a
    whole MAVLink frame (`auto_bind`), or the address given to `bind_peer` (a caller that checks
    more, such as bridge/link.py, which binds to the vehicle it engaged, turns `auto_bind` off).
    Until then it takes datagrams from anyone and sends nothing; from then on it takes only the
    peer's and sends only to it. `udpbcast` keeps pymavlink's broadcast behaviour.

    `on_foreign(data, address)`, when set, is called with each datagram dropped for coming from
    another address than the peer (after counting it), so that its caller can check it in full.
    """

    def __init__(self, url: str, kind: str, conn, rcvbuf_bytes: int) -> None:
        self.url = url
        self.kind = kind
        self._conn = conn
        self.rcvbuf_bytes = rcvbuf_bytes
        self.closed = False
        self.bytes_sent = 0
        self.bytes_received = 0
        self.datagrams = kind == "udp"
        self.peer: tuple[str, int] | None = None
        self.auto_bind = True
        self.foreign_datagrams = 0  # datagrams from an address other than the peer, dropped
        # called with each of them, (bytes, address): bridge/link.py checks them in full
        self.on_foreign: Callable[[bytes, tuple[str, int]], None] | None = None
        self.unsent_no_peer = 0  # sends dropped because udpin has no peer yet
        scheme = url.split(":", 1)[0]
        self._one_peer = kind == "udp" and scheme != "udpbcast"
        if self._one_peer and not getattr(conn, "udp_server", True):  # udpout
            host, port = conn.destination_addr
            try:
                self.peer = (socket.gethostbyname(host), int(port))
            except OSError as exc:
                raise TransportError(url, f"cannot resolve {host!r}: {exc}") from None

    @property
    def one_peer(self) -> bool:
        """True for a UDP connection that talks to one peer (udpin, udpout; not udpbcast)."""
        return self._one_peer

    def bind_peer(self, address: tuple[str, int]) -> None:
        """Talk to `address` only, from now on (a `udpin` connection; see the class)."""
        if not self._one_peer:
            raise TransportError(self.url, "only a UDP connection has a peer to bind")
        address = (str(address[0]), int(address[1]))
        if address != self.peer:
            log.info("%s: bound to %s:%d", self.url, *address)
        self.peer = address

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
        if self._one_peer:
            if self.peer is None:
                self.unsent_no_peer += 1
                return
            try:
                self._conn.port.sendto(chunk, self.peer)
            except OSError as exc:  # e.g. ECONNREFUSED from an earlier datagram: dropped
                log.debug("udp send on %s failed: %s", self.url, exc)
            return
        self._conn.write(chunk)

    def recv(self) -> list[bytes]:
        return [data for data, _ in self.recv_from()]

    def recv_from(self) -> list[tuple[bytes, tuple[str, int] | None]]:
        """What `recv()` returns, each item with the address it came from (None on TCP and
        serial)."""
        if self.closed:
            return []
        out: list[tuple[bytes, tuple[str, int] | None]] = []
        for _ in range(_MAX_READS_PER_RECV):
            if self._one_peer:
                chunk, addr = self._read_datagram()
                if chunk is None:
                    break
                if self.peer is None and self.auto_bind and starts_with_frame(chunk):
                    self.bind_peer(addr)
                if self.peer is not None and addr != self.peer:
                    self.foreign_datagrams += 1
                    if self.on_foreign is not None:
                        self.on_foreign(bytes(chunk), addr)
                    if self.foreign_datagrams == 1:
                        log.warning(
                            "%s: datagrams from %s:%d ignored (peer %s:%d)",
                            self.url, *addr, *self.peer,
                        )  # fmt: skip
                    continue
            else:
                chunk, addr = self._read_once(), None
                if not chunk:
                    break
            out.append((bytes(chunk), addr))
        self.bytes_received += sum(len(c) for c, _ in out)
        return out

    def _read_datagram(self) -> tuple[bytes | None, tuple[str, int] | None]:
        """One datagram and its source; (None, None) when none is waiting."""
        try:
            data, addr = self._conn.port.recvfrom(_UDP_MAX_BYTES)
        except (BlockingIOError, InterruptedError):
            return None, None
        except OSError as exc:  # e.g. ECONNREFUSED after sending to a closed port
            log.debug("udp receive on %s: %s", self.url, exc)
            return None, None
        return data, (addr[0], int(addr[1]))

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
    elif kind in ("udp", "tcp"):
        _, host, port = norm.split(":")
        _check_resolves(url, host, int(port))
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
