"""Server discovery: ``dns:///host:port`` names every env-server behind a DNS name.

A Kubernetes headless Service answers its name with one address per ready pod. A handle lives
on the server that made it, so a client spreads its instances over the servers itself (as the
Rust agent does) rather than letting gRPC balance calls: :func:`resolve` lists the servers.
The syntax is gRPC's naming scheme without an authority (the system resolver answers).
``Client("dns:///host:port")`` itself connects to one of the addresses (grpc's ``pick_first``).
"""

from __future__ import annotations

import ipaddress
import socket
from typing import Callable, List, Optional, Sequence

Resolver = Callable[[str, int], Sequence[str]]


def system_resolver(host: str, port: int) -> List[str]:
    """Every address of ``host`` by ``getaddrinfo`` (``/etc/hosts``, then DNS)."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    return [str(info[4][0]) for info in infos]


def parse_dns(target: str) -> Optional[tuple]:
    """``(host, port)`` of a ``dns:`` target, ``None`` for any other target; ``ValueError``
    naming the target when it is malformed."""
    if not target.startswith("dns:"):
        return None
    rest = target[len("dns:"):]

    def bad(why: str) -> ValueError:
        return ValueError(f"bad server target {target!r}: {why} (expected dns:///HOST:PORT)")

    if rest.startswith("//"):
        authority, sep, rest = rest[2:].partition("/")
        if not sep:
            raise bad("no host after 'dns://'")
        if authority:
            raise bad(f"a DNS authority ({authority!r}) is not supported: names are looked up "
                      "with the system resolver")
    if rest.startswith("["):
        host, sep, after = rest[1:].partition("]")
        if not sep:
            raise bad("an IPv6 address needs its closing ']'")
        if not after.startswith(":"):
            raise bad("no port")
        port = after[1:]
    else:
        host, sep, port = rest.rpartition(":")
        if not sep:
            raise bad("no port")
        if ":" in host:
            raise bad(f"{host!r} is not a host name")
    if not host:
        raise bad("no host")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise bad(f"{port!r} is not a port number")
    return host, int(port)


def resolve(targets: Sequence[str], resolver: Resolver = system_resolver) -> List[str]:
    """The servers ``targets`` (one target or a list) stand for: each ``dns:`` target becomes
    ``ip:port`` for every address of its name (sorted, without repeats; IPv6 in brackets), any
    other target stays as written. A name without addresses raises ``ConnectionError``."""
    if isinstance(targets, str):
        targets = [targets]
    out: List[str] = []
    for target in targets:
        parsed = parse_dns(target)
        if parsed is None:
            out.append(target)
            continue
        host, port = parsed
        try:
            addrs = sorted({ipaddress.ip_address(a) for a in resolver(host, port)},
                           key=lambda a: (a.version, a))
        except OSError as e:
            raise ConnectionError(f"cannot resolve {host!r} ({target}): {e}") from e
        if not addrs:
            raise ConnectionError(f"{host!r} ({target}) resolves to no address")
        out += [f"[{a}]:{port}" if a.version == 6 else f"{a}:{port}" for a in addrs]
    return out
