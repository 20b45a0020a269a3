"""Child-process entry point: meshcat's own server, listening on the loopback address only.

Run by ``server.MeshcatServer`` as ``python -m rwref.viz._loopback_server``; not for users.

Why a wrapper is needed (read in meshcat 0.3.2, ``meshcat/servers/zmqserver.py``):
``ZMQWebSocketBridge(host="127.0.0.1")`` uses ``host`` for the ZMQ socket and for the
printed URL, but the web server is started with ``self.app.listen(port)``, and tornado's
``listen`` without an ``address`` accepts connections on every network interface. We
keep meshcat's bridge unchanged and only give that one ``listen`` call the loopback
address.

The bridge's page (``/static/`` and ``/static/index.html``) is meshcat's own
``index.html`` with rwref's overlay script added (``legend.live_page``: the class legend,
``#hide=...``, camera presets); every other file is still served by meshcat's handler.

The child also watches its parent: when the parent dies (even by SIGKILL, when no atexit
handler can run), the child is re-parented, ``os.getppid()`` changes, and it exits.
"""

from __future__ import annotations

import argparse
import os
import sys

LOOPBACK = "127.0.0.1"


def _set_parent_death_signal() -> None:
    """Linux only, best effort: ask the kernel to SIGTERM us when our parent exits."""
    try:
        import ctypes
        import signal
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:     # not Linux, or no libc symbol: the ppid watchdog still works
        pass


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, default=None, help="web port (default: 7000 and up)")
    parser.add_argument("--parent-pid", type=int, required=True)
    args = parser.parse_args(argv)

    _set_parent_death_signal()
    if os.getppid() != args.parent_pid:          # the parent died before we got here
        return 1

    import tornado.ioloop
    import tornado.web
    from meshcat.servers.zmqserver import VIEWER_HTML, VIEWER_ROOT, ZMQWebSocketBridge

    from ..viz.legend import live_page

    with open(os.path.join(VIEWER_ROOT, VIEWER_HTML), encoding="utf-8") as f:
        page = live_page(f.read())

    class LivePage(tornado.web.RequestHandler):
        def get(self):
            self.set_header("Content-Type", "text/html; charset=utf-8")
            self.set_header("Cache-Control", "no-store")
            self.write(page)

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            # add_handlers puts these rules ahead of meshcat's "/static/(.*)" file handler.
            app.add_handlers(r".*", [(r"/static/(?:index\.html)?", LivePage)])
            listen = app.listen

            def listen_on_loopback(port, **kwargs):
                kwargs["address"] = LOOPBACK
                return listen(port, **kwargs)

            app.listen = listen_on_loopback
            return app

    bridge = LoopbackBridge(host=LOOPBACK, port=args.port)

    def check_parent():
        if os.getppid() != args.parent_pid:
            tornado.ioloop.IOLoop.current().stop()

    tornado.ioloop.PeriodicCallback(check_parent, 250).start()
    # The parent reads these two lines to learn where we listen.
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
