"""Start and stop meshcat's server, bound to 127.0.0.1 only (DESIGN.md §9).

``meshcat.Visualizer()`` starts a server whose web port listens on every network
interface. We instead run meshcat's own bridge in a child process through the thin
wrapper ``_loopback_server.py`` (it passes the loopback address to tornado's
``listen``), and talk to it over its ZMQ socket exactly as ``meshcat.Visualizer`` does:
a 3-frame message ``[type, path, msgpack(command)]`` answered by ``b"ok"``.

A server never outlives its owner:

* ``with MeshcatServer() as server: ...`` stops it on leaving the block, even on error;
* every started server is also stopped by an ``atexit`` hook;
* the child is the leader of its own process group; ``stop()`` sends SIGTERM to the
  group, waits, then SIGKILL;
* if the owner dies without running any of that (SIGKILL), the child notices that it
  was re-parented and exits (see ``_loopback_server.py``).

    with MeshcatServer() as server:
        server.send_all(scene.commands())
        print(server.web_url)          # http://127.0.0.1:7000/static/
"""

from __future__ import annotations

import atexit
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
import weakref

from .commands import pack_command

__all__ = ["MeshcatServer", "LOOPBACK"]

LOOPBACK = "127.0.0.1"

_LIVE: "weakref.WeakSet[MeshcatServer]" = weakref.WeakSet()


def _stop_all_at_exit() -> None:
    for server in list(_LIVE):
        server.stop()


atexit.register(_stop_all_at_exit)


class MeshcatServer:
    """One meshcat server process listening on 127.0.0.1.

    port            web port; None lets meshcat pick the first free one from 7000 up
    startup_timeout seconds to wait for the child to report its URLs
    reply_timeout   seconds to wait for the server's "ok" after each command
    """

    def __init__(self, port: int | None = None, startup_timeout: float = 30.0,
                 reply_timeout: float = 30.0):
        if port is not None and not (0 < int(port) < 65536):
            raise ValueError(f"port: expected 1..65535, got {port}")
        self.port = None if port is None else int(port)
        self.startup_timeout, self.reply_timeout = startup_timeout, reply_timeout
        self.proc: subprocess.Popen | None = None
        self.zmq_url: str | None = None
        self.web_url: str | None = None
        self._socket = None
        self._log = None

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> "MeshcatServer":
        if self.proc is not None:
            raise RuntimeError("MeshcatServer.start: already started")
        args = [sys.executable, "-u", "-m", "rwref.viz._loopback_server",
                "--parent-pid", str(os.getpid())]
        if self.port is not None:
            args += ["--port", str(self.port)]
        # stderr (meshcat logs every browser connection) goes to a file, so a full pipe can
        # never block the server; it is shown if the start fails.
        self._log = tempfile.TemporaryFile(prefix="rwref-meshcat-", suffix=".log")
        self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=self._log, start_new_session=True)
        _LIVE.add(self)
        try:
            self._read_urls()
            self._connect()
        except BaseException:
            self.stop()
            raise
        return self

    def _read_urls(self) -> None:
        deadline = time.monotonic() + self.startup_timeout
        found: dict = {}
        buffer = b""
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while len(found) < 2:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RuntimeError(f"meshcat server did not start within "
                                       f"{self.startup_timeout} s{self._log_tail()}")
                if not sel.select(timeout=min(left, 0.2)):
                    if self.proc.poll() is not None:
                        raise RuntimeError(f"meshcat server exited with code "
                                           f"{self.proc.returncode}{self._log_tail()}")
                    continue
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    self.proc.wait(timeout=5)
                    raise RuntimeError(f"meshcat server exited with code "
                                       f"{self.proc.returncode}{self._log_tail()}")
                buffer += chunk
                *lines, buffer = buffer.split(b"\n")
                for line in lines:
                    key, _, value = line.decode("utf-8", "replace").strip().partition("=")
                    if key in ("zmq_url", "web_url"):
                        found[key] = value
        self.zmq_url, self.web_url = found["zmq_url"], found["web_url"]

    def _log_tail(self) -> str:
        if self._log is None:
            return ""
        try:
            self._log.seek(0)
            text = self._log.read().decode("utf-8", "replace")
        except (OSError, ValueError):
            return ""
        return ("\n--- server log ---\n" + text[-2000:]) if text else ""

    def _connect(self) -> None:
        import zmq
        sock = zmq.Context.instance().socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, int(self.reply_timeout * 1000))
        sock.setsockopt(zmq.SNDTIMEO, int(self.reply_timeout * 1000))
        sock.connect(self.zmq_url)
        self._socket = sock

    def stop(self) -> None:
        """Stop the server and reap it: SIGTERM to its process group, then SIGKILL."""
        if self._socket is not None:
            self._socket.close(linger=0)
            self._socket = None
        proc, self.proc = self.proc, None
        if proc is not None:
            if proc.poll() is None:
                self._signal_group(proc, signal.SIGTERM)
                try:
                    proc.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    self._signal_group(proc, signal.SIGKILL)
                    proc.wait(timeout=5)
            # The child is a group leader: kill anything it may have left in its group.
            self._signal_group(proc, signal.SIGKILL)
            if proc.stdout is not None:
                proc.stdout.close()
        if self._log is not None:
            self._log.close()
            self._log = None
        _LIVE.discard(self)

    @staticmethod
    def _signal_group(proc, sig) -> None:
        try:
            os.killpg(proc.pid, sig)     # pgid == pid: start_new_session made it a leader
        except (ProcessLookupError, PermissionError):
            pass

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def __enter__(self) -> "MeshcatServer":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def __del__(self):
        try:
            self.stop()
        except Exception:
            pass

    # -- talking to the viewer ---------------------------------------------------------------
    def send(self, cmd: dict) -> None:
        """Send one command dict (see ``commands.py``); waits for the server's reply."""
        if self._socket is None:
            raise RuntimeError("MeshcatServer.send: the server is not running")
        import zmq
        frames = [cmd["type"].encode("utf-8"), cmd["path"].encode("utf-8"), pack_command(cmd)]
        try:
            self._socket.send_multipart(frames)
            reply = self._socket.recv()
        except zmq.error.Again as e:
            self.stop()          # a REQ socket that missed its reply cannot be reused
            raise RuntimeError(f"meshcat server did not answer within {self.reply_timeout} s") from e
        if reply != b"ok":
            raise RuntimeError(f"meshcat server refused {cmd['type']} {cmd['path']}: {reply!r}")

    def send_all(self, cmds) -> None:
        for cmd in cmds:
            self.send(cmd)
