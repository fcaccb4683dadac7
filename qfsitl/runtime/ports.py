"""Which loopback ports are free: for tests and benchmarks that start SITL processes.

A SITL instance N uses the UDP ports of ``qfsitl.mavlink.ports.SITL_UDP_BASES`` + N (the
offboard's, the vehicle's offboard and ground-station links', and the ground station's:
every vehicle streams to ``GCS_PORT``, the tests give each instance its own
``gcs_port(N)``). The bases are ten apart or more only in part (``gcs_port(N)`` is
``offboard_port(N + 10)``), so an instance is free only if its neighbours' ports are free
too.
The ports and their bases are :mod:`qfsitl.mavlink.ports`'s; this module only asks the
kernel about them.
"""

from __future__ import annotations

import socket
from collections.abc import Iterable

from qfsitl.mavlink.ports import GCS_PORT, LOOPBACK, OFFBOARD_PORT_BASE, SITL_UDP_BASES

OVERLAP = GCS_PORT - OFFBOARD_PORT_BASE
"""Instances this far apart share a UDP port (the GCS port of N is the offboard's of N + 10)."""
_LOOPBACK_HEX = socket.inet_aton(LOOPBACK)[::-1].hex().upper()
"""The loopback address as ``/proc/net/udp`` writes it (little-endian hex, ``0100007F``)."""


def port_free(port: int, kind: int = socket.SOCK_DGRAM) -> bool:
    """True when ``port`` on 127.0.0.1 can be bound now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def free_tcp_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports on 127.0.0.1 that the kernel says are free now."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind((LOOPBACK, 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that the kernel says is free now."""
    return free_tcp_ports(1)[0]


def instance_free(n: int, tcp_bases: Iterable[int] = ()) -> bool:
    """True when SITL instance ``n`` (and ``n`` ± 10) can start without a port clash."""
    near = (n - OVERLAP, n, n + OVERLAP)
    udp_ok = all(port_free(b + m) for b in SITL_UDP_BASES for m in near if m >= 0)
    return udp_ok and all(port_free(b + n, socket.SOCK_STREAM) for b in tcp_bases)


def free_instance(candidates: Iterable[int], tcp_bases: Iterable[int] = ()) -> int:
    """The first free instance among ``candidates``."""
    bases = tuple(tcp_bases)
    for n in candidates:
        if instance_free(n, bases):
            return n
    raise RuntimeError("no free SITL instance")


def udp_queues(ports: Iterable[int]) -> dict[int, tuple[int, int]]:
    """{port: (receive queue bytes, drops)} of the 127.0.0.1 UDP sockets bound to ``ports``
    (Linux ``/proc/net/udp``; empty elsewhere): lets a fuzzer wait instead of overflowing."""
    wanted = set(ports)
    out: dict[int, tuple[int, int]] = {}
    try:
        fh = open("/proc/net/udp")
    except OSError:
        return out
    with fh:
        next(fh, None)
        for line in fh:
            f = line.split()
            addr, port_hex = f[1].split(":")
            port = int(port_hex, 16)
            if addr == _LOOPBACK_HEX and port in wanted:
                out[port] = (int(f[4].split(":")[1], 16), int(f[-1]))
    return out
