"""Who may reach a racebound listener: the loopback rule, the shared token and where it
is read from (:data:`TOKEN_ENV`), and the bearer-token check of a handshake."""

from __future__ import annotations

import hmac
import ipaddress
import os
from typing import TYPE_CHECKING

from racebound.sim.wire import TOKEN_ENV

if TYPE_CHECKING:
    from websockets.datastructures import Headers



def env_token() -> str | None:
    """The token from :data:`TOKEN_ENV`; None when unset or empty."""
    return os.environ.get(TOKEN_ENV) or None


def is_loopback(host: str) -> bool:
    """True if ``host`` only accepts connections from this machine."""
    if host.lower() in ("localhost", "localhost.", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to any interface


def reachability(host: str, port: int) -> str:
    """Who can open a connection to ``host:port``, in words."""
    if is_loopback(host):
        return f"only processes on this machine (loopback {host}:{port})"
    if host in ("", "0.0.0.0", "::", "[::]"):
        return (f"any host that can reach this machine on port {port} (every network "
                "interface)")
    return f"any host that can reach {host}:{port}"


def exposure_refusal(host: str, port: int, token: str | None, insecure: bool,
                     could: str) -> str | None:
    """The one rule of every racebound listener: beyond loopback, a token or an explicit
    ``--insecure``. Returns why ``host`` is refused (``could``: what a stranger could do
    there, e.g. "run races"), or ``None`` when it may listen."""
    if token is not None or insecure or is_loopback(host):
        return None
    return (f"--host {host} listens beyond loopback without a token: "
            f"{reachability(host, port)} could {could}. Set a token (--token TOKEN or "
            f"${TOKEN_ENV}) or pass --insecure ($RACEBOUND_INSECURE=1) to allow it.")


def token_ok(headers: "Headers", token: str) -> bool:
    """Exactly one ``Authorization: Bearer <token>`` header with the right token.
    Header values arrive as ASCII with undecodable bytes as surrogates; they are
    compared as the raw bytes, so any value is just a wrong token, never an error."""
    try:
        values = headers.get_all("Authorization")
        if len(values) != 1:
            return False
        scheme, _, given = values[0].partition(" ")
        raw = given.strip().encode("utf-8", "surrogateescape")
        return scheme.lower() == "bearer" and hmac.compare_digest(raw, token.encode("utf-8"))
    except UnicodeError:  # a surrogate outside surrogateescape's range
        return False


__all__ = ["env_token", "exposure_refusal", "is_loopback", "reachability",
           "token_ok"]
