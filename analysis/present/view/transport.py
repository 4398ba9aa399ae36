"""The viewer's HTTP transport: a threading HTTP server that hands each GET to
:meth:`Viewer.handle` and writes its :class:`Response` back. Nothing else lives here."""

from __future__ import annotations

import socket
import sys
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from analysis.present.view.app import Response, Viewer

__all__ = ["ViewServer"]


class _Handler(BaseHTTPRequestHandler):
    server: "ViewServer"
    protocol_version = "HTTP/1.1"

    def _answer(self, method: str) -> None:
        url = urlsplit(self.path)
        query = dict(parse_qsl(url.query, keep_blank_values=True))
        headers = {k.lower(): v for k, v in self.headers.items()}
        response = self.server.viewer.handle(url.path, query, headers, method)
        self._write(response, body=method != "HEAD")

    def _write(self, response: Response, body: bool = True) -> None:
        self.send_response(response.status)
        self.send_header("Content-Type", response.content_type)
        self.send_header("Content-Length", str(len(response.body)))
        for name, value in response.headers.items():
            self.send_header(name, value)
        self.end_headers()
        if body:
            self.wfile.write(response.body)

    def do_GET(self) -> None:  # noqa: N802 - http.server's naming
        self._answer("GET")

    def do_HEAD(self) -> None:  # noqa: N802
        self._answer("HEAD")

    def _refuse(self) -> None:
        self._answer(self.command)

    do_POST = do_PUT = do_DELETE = do_PATCH = _refuse

    def log_message(self, format: str, *args: Any) -> None:
        if self.server.verbose:
            sys.stderr.write(f"view: {self.address_string()} {format % args}\n")


class ViewServer(ThreadingHTTPServer):
    """Serves one :class:`Viewer` on ``host:port`` (port 0: any free port)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, viewer: Viewer, host: str = "127.0.0.1", port: int = 8050,
                 verbose: bool = False) -> None:
        self.viewer, self.verbose = viewer, verbose
        if ":" in host.strip("[]"):
            self.address_family = socket.AF_INET6
        super().__init__((host.strip("[]"), port), _Handler)

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    @property
    def url(self) -> str:
        raw = self.server_address[0]
        host = raw.decode() if isinstance(raw, bytes) else str(raw)
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        self.shutdown()
        self.server_close()
        self.viewer.close()
