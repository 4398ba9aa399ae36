"""``racebound view``: the live viewer's command."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from typing import Any
from urllib.parse import quote

from analysis.cli import UsageError
from analysis.cli.args import add_store, add_token, in_dir, port, store_url, token


def configure(p: argparse.ArgumentParser) -> None:
    p.description = ("Serve a local web page over a sample store (SQLite or PostgreSQL, "
                     "opened read-only) that updates while explorations write to it: per "
                     "exploration a rotatable 3D view of the weight space with boundary "
                     "points and surface normals, the 2D projections, the running volume "
                     "estimate and samples by phase; click a sample to replay its race "
                     "beside its nearest sample of the other class. /compare shows the "
                     "planners' envelopes and rule sets side by side. Works offline.")
    p.add_argument("run_dir", metavar="RUN_DIR", nargs="?", type=in_dir, default=None,
                   help="an explore --out or campaign directory: its sample store and "
                        "exploration records (boundary halfspaces)")
    add_store(p, "the sample store (default: the RUN_DIR's, else $RACEBOUND_STORE, else the "
                 "server's default store)", type=store_url)
    p.add_argument("--host", default="127.0.0.1",
                   help="listen address (default loopback; any other needs a token)")
    p.add_argument("--port", type=port, default=8050, help="listen port; 0 = any free port "
                                                          "(default %(default)s)")
    add_token(p, "token the page must present, required when --host is not a loopback "
                 "address")
    p.add_argument("--insecure", action="store_true",
                   default=os.environ.get("RACEBOUND_INSECURE", "") not in ("", "0"),
                   help="allow listening beyond loopback without a token (anyone who can "
                        "reach the port can read the samples); default $RACEBOUND_INSECURE")
    p.add_argument("--exploration", default=None, metavar="ID",
                   help="open the page on this exploration (default: the first)")
    p.add_argument("--sample", default=None, metavar="ID",
                   help="open the page on this sample's replay (default: none)")
    p.add_argument("--verbose", action="store_true", help="log every request on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.access import exposure_refusal

    from analysis.present.view.app import Viewer
    from analysis.present.view.source import default_store
    from analysis.present.view.transport import ViewServer

    secret = token(args)
    refused = exposure_refusal(args.host, args.port, secret, args.insecure,
                               "read the sample log")  # the rule of racebound serve
    if refused:
        raise UsageError(refused)
    run_dir = args.run_dir
    if run_dir is not None and not run_dir.is_dir():
        raise UsageError(f"{run_dir} is not a directory" if run_dir.exists()
                         else f"no run directory {run_dir}")
    wait = False
    if args.store is not None:
        store = args.store
    elif run_dir is not None:
        store, wait = str(default_store(run_dir)), True
    else:
        from server.store_url import default_store_path

        store = os.environ.get("RACEBOUND_STORE") or str(default_store_path())
    viewer = Viewer(store, run_dir, token=secret, wait_for_store=wait)
    if args.exploration is not None:
        viewer.model.find(args.exploration)
    if args.sample is not None:
        viewer.sample(args.sample)
    try:
        server = ViewServer(viewer, args.host, args.port, verbose=args.verbose)
    except OSError as exc:
        viewer.close()
        raise UsageError(f"cannot listen on {args.host}:{args.port}: "
                         f"{exc.strerror or exc}") from None
    query = []
    if secret is not None:
        query.append(f"token={quote(secret)}")
    if args.exploration:
        query.append(f"exploration={quote(args.exploration)}")
    if args.sample:
        query.append(f"sample={quote(args.sample)}")
    url = server.url + ("?" + "&".join(query) if query else "")
    print(f"racebound view: {url}", flush=True)
    print(f"  store {viewer.store_url} (read-only), {len(viewer.model.table)} samples, "
          f"{len(viewer.model.group_keys())} explorations" + (
              f", {len(viewer.model.records)} exploration records" if run_dir else ""),
          flush=True)
    if viewer.store_error is not None:
        print(f"racebound view: {viewer.store_error}; the page will show it once an "
              "exploration writes it", file=sys.stderr, flush=True)

    def stop(*_: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        viewer.close()
    return 0
