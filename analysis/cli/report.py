"""``racebound report``: an HTML report and a markdown summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from racebound.analysis.cli.args import count, in_path, out_dir, store_to_read


def configure(p: argparse.ArgumentParser) -> None:
    p.description = ("Write report.html (self-contained, figures embedded) and report.md "
                     "from a run directory and/or imported files: the authors' sample-log "
                     "JSON, SEMBAS result JSON, or racebound exploration records; and/or "
                     "explain a per-round table the authors published (--authors-table).")
    p.add_argument("inputs", nargs="*", metavar="RUN_DIR_OR_JSON", type=in_path)
    p.add_argument("--authors-table", type=in_path, default=None, metavar="FEATHER",
                   help="also explain this per-round table the authors published (their "
                        "repository toazbenj/scenario_visualization, "
                        "data/grid_search/vector/cost_stats_vec_cleaned.feather): its "
                        "entropies as published and one correction at a time, beside a "
                        "run directory's; alone, the report holds only that (default: "
                        "none)")
    p.add_argument("--out", type=out_dir, default=None,
                   help="output directory (default: the first input directory, or the "
                        "current directory for files)")
    p.add_argument("--title", default="racebound report", help="the report's title")
    p.add_argument("--no-explain", action="store_true",
                   help="do not fit surrogates when a run has no stored explanations")
    p.add_argument("--edge-cases", type=count(0, 20), default=2,
                   help="edge-case pairs replayed per exploration (default 2; 0: none)")
    p.add_argument("--store", action="append", default=[], metavar="PATH_OR_DSN",
                   type=store_to_read,
                   help="also explain the exploration samples in this sample log "
                        "(repeatable; default: none beyond the run directory's own log, "
                        "which is found by itself)")
    p.add_argument("--selection", choices=("fast", "exact"), default="fast",
                   help="model selection of the authors' surrogate pipeline: fast (default: "
                        "decision tree vs XGBoost by 3-fold CV on a 600-row sample, each "
                        "reading scored in one fold, refitted on all rows, SHAP on 1,500 "
                        "rows; fits the report's 5-minute budget) or exact (the authors' "
                        "four models, 10-fold CV and SHAP on every row; hours on 2 cores)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from racebound.analysis.present.report import build_report
    from racebound.analysis.explain.surrogates import get_protocol

    from racebound.analysis.explain.authors_table import read_authors_table
    from racebound.analysis.errors import AnalysisError
    from racebound.analysis.cli import UsageError

    if not args.inputs and args.authors_table is None:
        raise UsageError("give a run directory or file to report, or --authors-table FILE")
    authors = None
    if args.authors_table is not None:
        try:
            authors = read_authors_table(args.authors_table)
        except AnalysisError as exc:
            raise UsageError(f"--authors-table: {exc}") from None
    first = args.inputs[0] if args.inputs else None
    out = args.out or (first if first is not None and first.is_dir() else Path("."))
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    html_path, md_path, rep = build_report(args.inputs, out, title=args.title,
                                           explain=not args.no_explain,
                                           edge_cases=args.edge_cases, stores=args.store,
                                           log=log, protocol=get_protocol(args.selection),
                                           authors_table=authors, progress=not args.quiet)
    print(f"report: {html_path} ({len(rep.figures)} figures), {md_path}")
    return 0
