"""The meshcat server: bound to loopback only, and gone when closed."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

from autonav.viz.server import start_server

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/net/tcp")


def listening_addresses(pid: int) -> set[tuple[str, int]]:
    """(address, port) of the TCP sockets process ``pid`` listens on, from /proc."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink()
        except OSError:
            continue
        if str(target).startswith("socket:["):
            inodes.add(str(target)[8:-1])
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            addr_hex, port_hex = f[1].split(":")
            if len(addr_hex) == 8:
                addr = socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr_hex)[::-1])
            else:
                raw = bytes.fromhex(addr_hex)
                addr = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4)))
            out.add((addr, int(port_hex, 16)))
    return out


def test_server_listens_on_loopback_only_and_stops() -> None:
    s = start_server()
    try:
        assert s.zmq_url.startswith("tcp://127.0.0.1:") and s.web_url.startswith("http://127.0.0.1:")
        addrs = listening_addresses(s.proc.pid)
        web_port = int(s.web_url.rsplit(":", 1)[1].split("/")[0])
        assert ("127.0.0.1", web_port) in addrs
        assert len(addrs) == 2 and all(a == "127.0.0.1" for a, _ in addrs), addrs  # web page and ZeroMQ
        with socket.create_connection(("127.0.0.1", web_port), timeout=5):
            pass
    finally:
        s.close()
    assert not s.running
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", web_port), timeout=2):
        pass
    s.close()  # twice is fine


def test_tube_mesh_is_a_closed_ring_chain_around_the_polyline() -> None:
    import numpy as np

    from autonav.viz.meshcat_twin import tube_mesh

    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [10.0, 10.0, 0.0]])  # a repeat is dropped
    v, f = tube_mesh(pts, 0.5, sides=6)
    assert v.shape == (18, 3) and f.shape == (2 * 6 * 2, 3) and f.max() < len(v)
    # Every ring vertex lies at the radius from its point.
    d = np.linalg.norm(v.reshape(3, 6, 3) - pts[:3, None, :], axis=2)
    assert np.allclose(d, 0.5)
    assert tube_mesh(pts[:1], 0.5) is None
