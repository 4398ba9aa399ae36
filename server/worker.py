"""What runs inside a worker process: warm-up and one race, returned as plain data.

Kept free of asyncio and of the server's state so it pickles cheaply and can be reused
by any pool (the benchmark calls :func:`run_spec` in-process to measure the bare race).
"""

from __future__ import annotations

import importlib
import os
import pickle
import signal
import socket
import struct
import threading
import time
import traceback
from typing import Any

from .errors import RaceRejected, RaceTimeout, ServerError
from .store import encode_features

#: Short race run in each worker before serving: the simulator, its compiled kernels and the
#: scalar planner loaded, and every first-call cost paid.
WARM_UP = {"scenario": "inside_edge", "planner": "scalar", "solver": None,
           "cost_structure": "radial", "weights": [1.0, 0.25, 0.25], "metrics": ["pass"],
           "features": True}


def load_extensions(modules: tuple[str, ...]) -> None:
    """Import each module, which registers its scenarios, planners or cost structures
    (``sim.register_scenario``, ``planners.register_planner``...); the server does it
    before building its catalogue and every worker before warming up, so what the
    server offers its workers can race. :class:`ServerError` if one cannot be imported."""
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception as exc:  # deliberate: any failure of the module's own code
            raise ServerError(f"cannot import extension module {name!r}: "
                              f"{type(exc).__name__}: {exc}") from exc


_alarm_fired = False


def _on_alarm(signum: int, frame: Any) -> None:
    global _alarm_fired
    _alarm_fired = True
    raise RaceTimeout()


def run_spec(spec: dict[str, Any], timeout_s: float | None) -> dict[str, Any]:
    """Run the race described by a ``RaceSpec.to_dict()``.

    Returns decided, stopped_early, outcome (a ``sim.outcome.Outcome``), fingerprint,
    duration_ms and (when requested) compressed features. Raises RaceRejected or RaceTimeout; any
    other exception is a bug the caller logs and reports as ``race_failed``.
    """
    from sim import ConfigError, run_race

    global _alarm_fired
    use_alarm = timeout_s is not None and threading.current_thread() is threading.main_thread()
    _alarm_fired = False
    if use_alarm:
        previous = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, float(timeout_s))  # type: ignore[arg-type]
    start = time.perf_counter()
    try:
        result = run_race(spec["scenario"], spec["planner"], spec["weights"],
                          spec["cost_structure"], solver=spec["solver"],
                          rules=spec.get("rules", "authors"),
                          stop_when_decided=spec["metrics"], features=spec["features"])
    except ConfigError as exc:
        raise RaceRejected(str(exc)) from None
    except Exception:  # whatever the race raised: a timeout if the alarm interrupted it
        if _alarm_fired:  # RaceTimeout raised inside compiled code surfaces as another error
            raise RaceTimeout() from None
        raise
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    duration_ms = (time.perf_counter() - start) * 1e3
    return {
        "decided": list(result.decided),
        "stopped_early": result.stopped_early,
        "outcome": result.outcome,
        "fingerprint": result.fingerprint,
        "rules": result.rules,
        "solver": result.solver,
        "duration_ms": duration_ms,
        "features": (encode_features(result.features.to_arrays())
                     if result.features is not None else None),
    }


#: Frame header on a worker socket: payload length, then the pickled payload.
FRAME = struct.Struct("!I")


def _send(sock: socket.socket, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(FRAME.pack(len(data)) + data)


def _recv_exactly(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = sock.recv_into(view[got:])
        if k == 0:
            return None
        got += k
    return bytes(buf)


def serve(sock: socket.socket, extensions: tuple[str, ...] = ()) -> None:
    """Main of a server worker process, connected to the server by ``sock`` (one end of
    a socketpair): ignore SIGINT and SIGTERM (the parent owns shutdown: a signal sent to
    the whole process group, as systemd or ``timeout`` do, must not kill races the
    server is draining; the server ends its workers itself), import the ``extensions``
    (:func:`load_extensions`), run the warm-up race, send
    ``("ready", pid)``, then answer one request at a time until the server closes its
    end (EOF; the process then exits).

    A request is ``(RaceSpec.to_dict(), timeout_s)``; the reply is ``("ok", run_spec
    output)``, ``("rejected", message)``, ``("timeout", None)`` or ``("error",
    traceback text)``, each one length-prefixed pickled frame (:data:`FRAME`).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    load_extensions(extensions)
    run_spec(WARM_UP, timeout_s=None)
    try:
        _send(sock, ("ready", os.getpid()))
    except OSError:  # the server left while this worker warmed up (e.g. Ctrl-C at start)
        return
    while True:
        try:
            header = _recv_exactly(sock, FRAME.size)
        except OSError:  # the server is gone
            return
        if header is None:
            return
        body = _recv_exactly(sock, FRAME.unpack(header)[0])
        if body is None:
            return
        spec, timeout_s = pickle.loads(body)
        try:
            reply: tuple[str, Any] = ("ok", run_spec(spec, timeout_s))
        except RaceRejected as exc:
            reply = ("rejected", str(exc))
        except RaceTimeout:
            reply = ("timeout", None)
        except Exception:  # deliberate: a bug in a race is reported, the worker serves on
            reply = ("error", traceback.format_exc())
        try:
            _send(sock, reply)
        except OSError:  # the server is gone
            return


__all__ = ["FRAME", "WARM_UP", "load_extensions", "run_spec", "serve"]
