"""The meshcat server, bound to one address (127.0.0.1 unless the caller says otherwise).

meshcat's own launcher binds its ZeroMQ socket to 127.0.0.1 but its web server (tornado's
``listen(port)`` without an address) to every interface, and a ``SIGTERM`` to the parent
leaves it running. This module starts the same server (meshcat's ``ZMQWebSocketBridge``)
with both sockets on ``host``, in its own session (a Ctrl-C in the terminal reaches the
parent only, which then shuts the server down in order), and on Linux with the parent's death
as its own (``PR_SET_PDEATHSIG``), so it never outlives the run that started it.

Run as ``python -m autonav.viz.server --host 127.0.0.1``; it prints ``zmq_url=`` and
``web_url=`` lines, as meshcat's server does.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

from autonav.errors import AutonavError

LOOPBACK = "127.0.0.1"
START_TIMEOUT_S = 30.0


class ServerError(AutonavError, RuntimeError):
    """The meshcat server could not be started."""


@dataclass
class MeshcatServer:
    """A running meshcat server process (state: the process; :meth:`close` ends it).

    Attributes
    ----------
    host : str
        The address both sockets are bound to.
    zmq_url : str
        Where a ``meshcat.Visualizer`` connects (``tcp://host:port``).
    web_url : str
        Where a browser opens the scene.
    """

    proc: subprocess.Popen[bytes]
    host: str
    zmq_url: str
    web_url: str

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the server (SIGTERM, then SIGKILL) and wait for it; safe to call twice."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()

    @property
    def running(self) -> bool:
        return self.proc.poll() is None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: the child gets SIGTERM when the parent dies, however it dies (also SIGKILL)."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(Exception):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


def _read_lines(fd: int, deadline: float, want: tuple[str, ...]) -> dict[str, str] | None:
    """``key=value`` lines for every key in ``want`` from a pipe, or None when it ends or times out.

    Reads the raw file descriptor (a buffered reader would hold the second line where
    ``select`` cannot see it).
    """
    buf = b""
    found: dict[str, str] = {}
    with selectors.DefaultSelector() as sel:
        sel.register(fd, selectors.EVENT_READ)
        while len(found) < len(want):
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(timeout=left):
                return None
            chunk = os.read(fd, 4096)
            if not chunk:
                return None
            buf += chunk
            *lines, rest = buf.split(b"\n")
            buf = rest
            for raw in lines:
                line = raw.decode("utf-8", "replace").strip()
                key, sep, val = line.partition("=")
                if sep and key in want:
                    found[key] = val
    return found


def start_server(host: str = LOOPBACK, port: int | None = None, timeout_s: float = START_TIMEOUT_S) -> MeshcatServer:
    """Start a meshcat server bound to ``host`` (its web page on ``port``, or the first free from 7000).

    Raises
    ------
    ServerError
        The server exited or did not say where it listens within ``timeout_s``.
    """
    args = [sys.executable, "-u", "-m", "autonav.viz.server", "--host", host]
    if port is not None:
        args += ["--port", str(int(port))]
    # stderr to a file, not a pipe nobody drains (a full pipe would block the server).
    err_file = tempfile.TemporaryFile()
    proc = subprocess.Popen(
        args,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=err_file,
        start_new_session=True,  # Ctrl-C in the terminal reaches the run, which then closes the server
        preexec_fn=_die_with_parent,  # noqa: PLW1509 (only a prctl call, before exec)
    )
    if proc.stdout is None:
        raise ServerError("meshcat server: no output pipe")
    try:
        urls = _read_lines(proc.stdout.fileno(), time.monotonic() + timeout_s, ("zmq_url", "web_url"))
        if urls is None:
            err_file.seek(0)
            err = err_file.read()
            last = err.decode("utf-8", "replace").strip().splitlines()[-1:] or ["no answer"]
            raise ServerError(f"meshcat server on {host} did not start within {timeout_s:g} s: {last[0]}")
    except BaseException:
        MeshcatServer(proc, host, "", "").close()
        raise
    finally:
        err_file.close()
    return MeshcatServer(proc, host, urls["zmq_url"], urls["web_url"])


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - the server process
    ap = argparse.ArgumentParser(prog="autonav.viz.server", description="meshcat server bound to one address")
    ap.add_argument("--host", default=LOOPBACK)
    ap.add_argument("--port", type=int, default=None)
    a = ap.parse_args(argv)
    # The parent ends the server with SIGTERM: exit quietly.
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import functools

    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):  # type: ignore[misc]
        def make_app(self):  # type: ignore[no-untyped-def]
            app = super().make_app()
            # tornado's listen() without an address binds every interface: bind ours only.
            app.listen = functools.partial(app.listen, address=self.host)
            return app

    bridge = Bridge(host=a.host, port=a.port)
    sys.stdout.write(f"zmq_url={bridge.zmq_url}\nweb_url={bridge.web_url}\n")
    sys.stdout.flush()
    bridge.run()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
