"""What runs inside a race worker: warm-up, one race as a runner answers it
(:func:`race`), and the process pool's worker loop (:func:`serve`).

Kept free of asyncio, pydantic and the server's state, so a worker loads only what a
race needs and any runner can call :func:`race` (the process pool's workers, the
in-process runner, a cluster's tasks; the benchmarks, to measure the bare race).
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
from typing import TYPE_CHECKING, Any

from racebound.sim.case import DEFAULT_CASE, RaceCase

from ..errors import RaceRejected, RaceTimeout, ServerError, WorkerCrashed, WorkerError
from .base import FeatureForm, RaceAnswer, check_feature_form

if TYPE_CHECKING:
    import asyncio

#: What a worker answers for one race: ``("ok", RaceAnswer)``, ``("rejected",
#: message)``, ``("timeout", None)``, ``("error", traceback text)``, or, from a runner
#: whose race process died under it, ``("crashed", message)``.
Reply = tuple[str, Any]

#: Short race run in each worker before serving: the simulator, its compiled kernels and
#: the default planner loaded, the features path taken, and every first-call cost paid.
WARM_UP = DEFAULT_CASE.with_(metrics=("pass",), features=True)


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


def _import_for(case: RaceCase) -> None:
    """Import what ``case``'s race imports on first use (its planner's modules, cvxpy for
    the cvxpy solver), before its alarm is armed: an alarm landing inside an import can
    leave the interpreter's module table half built (a submodule in ``sys.modules``,
    its parent's attribute never set), and then every later race of this process that
    needs it fails (numpy's lazy ``testing`` recursed until RecursionError). A one-time
    import is the process's start-up, not the race's time."""
    if case.planner == "vector":
        from racebound.planners import vector, vector_authors  # noqa: F401
        if case.solver == "cvxpy":
            import cvxpy  # noqa: F401

            from racebound.planners import adjust_cvxpy  # noqa: F401


def _on_alarm(signum: int, frame: Any) -> None:
    global _alarm_fired
    _alarm_fired = True
    raise RaceTimeout(None)


def race(case: RaceCase, timeout_s: float | None = None,
         features: FeatureForm = "blob") -> RaceAnswer:
    """Run ``case`` and answer it as a runner does (see :class:`RaceAnswer`).

    ``timeout_s`` is enforced with SIGALRM when this runs in the main thread of its
    process (a race worker); elsewhere it is not (the caller bounds the race). The
    features, when the case asks for them, come back as ``features`` says.

    Raises:
        RaceRejected: the simulator refused the inputs (a ``sim.ConfigError``; the
            message is safe to send).
        RaceTimeout: the race ran past ``timeout_s``.
        Exception: anything else the race raised is a bug; the caller logs it.
    """
    from racebound.sim import ConfigError, run_case

    check_feature_form(features)
    global _alarm_fired
    use_alarm = timeout_s is not None and threading.current_thread() is threading.main_thread()
    _alarm_fired = False
    if use_alarm:
        _import_for(case)
        previous = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, float(timeout_s))  # type: ignore[arg-type]
    start = time.perf_counter()
    try:
        result = run_case(case)
    except ConfigError as exc:
        raise RaceRejected(str(exc)) from None
    except Exception:  # whatever the race raised: a timeout if the alarm interrupted it
        if _alarm_fired:  # RaceTimeout raised inside compiled code surfaces as another error
            raise RaceTimeout(timeout_s) from None
        raise
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    if _alarm_fired:  # the race caught the alarm's exception itself (a solver wrapper's
        # broad except) and went on: past its limit, and its answer is not to be trusted
        raise RaceTimeout(timeout_s)
    duration_ms = (time.perf_counter() - start) * 1e3
    recorded: Any = result.features
    if recorded is not None and features == "blob":
        from ..store import encode_features

        recorded = encode_features(recorded.to_arrays())
    return RaceAnswer(result.outcome, result.decided, result.stopped_early,
                      len(result.rounds), result.fingerprint, result.case.solver,
                      duration_ms, recorded)


def settle(fut: asyncio.Future[RaceAnswer], reply: Reply, timeout_s: float | None) -> None:
    """Resolve a race's future from its :data:`Reply` (a future already done, cancelled
    by its submitter, is left as it is); ``timeout_s`` is the race's limit."""
    if fut.done():
        return
    outcome, value = reply
    if outcome == "ok":
        fut.set_result(value)
    elif outcome == "rejected":
        fut.set_exception(RaceRejected(value))
    elif outcome == "timeout":
        fut.set_exception(RaceTimeout(timeout_s))
    elif outcome == "crashed":
        fut.set_exception(WorkerCrashed(value))
    else:
        fut.set_exception(WorkerError(value))


def reply_of(fut: asyncio.Future[RaceAnswer]) -> Reply:
    """A race's resolved future as its :data:`Reply` (:func:`settle`'s inverse)."""
    exc = fut.exception()
    if exc is None:
        return ("ok", fut.result())
    if isinstance(exc, RaceRejected):
        return ("rejected", str(exc))
    if isinstance(exc, RaceTimeout):
        return ("timeout", None)
    if isinstance(exc, WorkerCrashed):
        return ("crashed", str(exc))
    return ("error", str(exc))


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


def serve(sock: socket.socket, extensions: tuple[str, ...] = (),
          warm_up: tuple[RaceCase, ...] = (WARM_UP,)) -> None:
    """Main of a server worker process, connected to the server by ``sock`` (one end of
    a socketpair): ignore SIGINT and SIGTERM (the parent owns shutdown: a signal sent to
    the whole process group, as systemd or ``timeout`` do, must not kill races the
    server is draining; the server ends its workers itself), import the ``extensions``
    (:func:`load_extensions`), run the ``warm_up`` races, send
    ``("ready", pid)``, then answer one request at a time until the server closes its
    end (EOF; the process then exits).

    A request is ``(cases, timeout_s, features)``, a batch of cases raced one after the
    other (see :func:`race`); the reply is ``("done", [one per case])``, each
    ``("ok", RaceAnswer)``, ``("rejected", message)``, ``("timeout", None)`` or
    ``("error", traceback text)``; each message is one length-prefixed pickled frame
    (:data:`FRAME`).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    load_extensions(extensions)
    for case in warm_up:
        race(case)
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
        cases, timeout_s, form = pickle.loads(body)
        replies: list[tuple[str, Any]] = []
        for case in cases:
            try:
                replies.append(("ok", race(case, timeout_s, form)))
            except RaceRejected as exc:
                replies.append(("rejected", str(exc)))
            except RaceTimeout:
                replies.append(("timeout", None))
            except Exception:  # deliberate: a bug in a race is reported, the worker serves on
                replies.append(("error", traceback.format_exc()))
        try:
            _send(sock, ("done", replies))
        except OSError:  # the server is gone
            return


def main(argv: list[str]) -> None:
    """``python -m racebound.server.runners.worker FD [EXTENSION...]``: :func:`serve` on
    the inherited socket FD (a :class:`~server.runners.pool.ProcessRunner` of the
    ``"subprocess"`` context starts it so). It exits as soon as its parent is gone
    (a ``kill -9`` included), even mid-race: it is the parent's, and nothing waits for
    its answer then."""
    import sys

    sock = socket.socket(fileno=int(argv[0]))
    parent = os.getppid()

    def orphaned() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=orphaned, daemon=True, name="racebound-orphan-watch").start()
    serve(sock, tuple(argv[1:]))
    sys.exit(0)


__all__ = ["FRAME", "Reply", "WARM_UP", "load_extensions", "main", "race", "reply_of", "serve",
           "settle"]


if __name__ == "__main__":  # the module's own copy, not this __main__ one, serves
    import sys

    from racebound.server.runners.worker import main as _main

    _main(sys.argv[1:])
