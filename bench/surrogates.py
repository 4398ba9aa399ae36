"""Evidence for racebound's own action surrogate: candidate models compared on the
accuracy of their action predictions on held-out races and on how stable their SHAP
entropy is over seeds (a seed moves the train/test split, the forest's bootstrap and
the rows explained). Also prints the authors' pipeline's entropy over seeds, as
published and with every correction, and with ``--tree-only`` with the decision tree as
its only candidate (the model the authors' selection picked for scalar experiment 1).

``--ten-fold`` runs the authors' pipeline as published with the selection of the exact
protocol restricted to the two models the authors' selection ended with (10-fold CV RMSE
on every row, decision tree against XGBoost; the random forest and gradient boosting
with library defaults cost hours), the winner refitted on every row and SHAP on every
row: which model the authors' own selection would pick on racebound's tables.

``--authors-table FILE`` prints the fast protocol's spread over seeds on a table the
authors published (as published, SHAP on the protocol's 1,500-row sample): the noise
against which the report calls a published figure reproduced.

Usage: python bench/surrogates.py RUN_DIR [--seeds 0,1,2] [--rules authors]
       [--no-candidates] [--no-authors] [--tree-only] [--ten-fold] [--authors-table FILE]

RUN_DIR is a grid run with features (``racebound grid RUN_DIR``). Prints, per candidate
and table, the median seconds, the accuracy (mean and spread over seeds) and the entropy
(mean and standard deviation over seeds).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--rules", default=None, help="only this rule set")
    parser.add_argument("--experiments", default="2")
    parser.add_argument("--no-authors", action="store_true",
                        help="skip the authors' model over seeds")
    parser.add_argument("--authors-table", type=Path, default=None,
                        help="also the fast protocol over seeds on this published table")
    parser.add_argument("--no-candidates", action="store_true",
                        help="skip the comparison of racebound's candidate surrogates")
    parser.add_argument("--ten-fold", action="store_true",
                        help="the authors' pipeline as published with 10-fold CV on every "
                             "row between a decision tree and XGBoost, SHAP on every row")
    parser.add_argument("--tree-only", action="store_true",
                        help="also run the authors' pipeline with the decision tree as the "
                             "only candidate (the model their selection picked for scalar "
                             "experiment 1)")
    args = parser.parse_args()
    from analysis.explain.explanations import SurrogateSettings
    from analysis.explain.surrogates import FAST, PIPELINES, RaceboundDefault, SelectionProtocol
    from analysis.explain.surrogates.run import round_data

    seeds = [int(s) for s in args.seeds.split(",")]
    base = SurrogateSettings()
    candidates = {
        "forest 60x8, 30% features (default)": base,
        "forest 60x8, 30% features, 6k rows": replace(base, max_train_rows=6_000),
        "tree depth 8": replace(base, model="tree", max_features=None),
    }
    experiments = {int(x) for x in args.experiments.split(",")}
    tables = [t for t in round_data(args.run_dir) if t.experiment in experiments
              and (args.rules is None or t.rules == args.rules)]
    print(f"{len(tables)} tables, seeds {seeds}")
    for name, settings in ({} if args.no_candidates else candidates).items():
        pipe = RaceboundDefault(settings)
        for data in tables:
            acc, ent, secs = [], [], []
            for seed in seeds:
                start = time.perf_counter()
                res = pipe.explain(data, seed=seed)
                secs.append(time.perf_counter() - start)
                acc.append(res.cv_score)
                ent.append(res.entropy or float("nan"))
            print(f"{name:40s} {data.label:24s} accuracy {statistics.mean(acc):.3f} "
                  f"(range {min(acc):.3f}-{max(acc):.3f}), entropy {statistics.mean(ent):.3f}"
                  f" +- {statistics.pstdev(ent):.3f} nats, {statistics.median(secs):.1f} s")
    for name in ("as-published", "all-corrections"):
        for data in ([] if args.no_authors else tables):
            ent, r2 = [], []
            for seed in seeds:
                res = PIPELINES[name].explain(data, seed=791 + seed, protocol=FAST)
                ent.append(res.entropy or float("nan"))
                r2.append(res.cv_score)
            print(f"{'authors model, ' + name + ', fast':40s} {data.label:24s} R^2 "
                  f"{statistics.mean(r2):.3f}, entropy {statistics.mean(ent):.3f} +- "
                  f"{statistics.pstdev(ent):.3f} nats")
    if args.tree_only:
        tree = SelectionProtocol("tree only", 3, 600, 1_500, ("dt",), validation_folds=1)
        for data in round_data(args.run_dir):
            if args.rules is not None and data.rules != args.rules:
                continue
            cache: dict = {}
            pub = PIPELINES["as-published"].explain(data, protocol=tree, cache=cache)
            fix = PIPELINES["all-corrections"].explain(data, protocol=tree, cache=cache)
            print(f"{'authors pipeline, decision tree':40s} {data.label:24s} R^2 "
                  f"{pub.cv_score:.3f}, entropy as published {pub.entropy:.3f} "
                  f"(R^2 on raw rows {pub.explained_r2:.3f}), all corrections "
                  f"{fix.entropy:.3f} nats")
    ten = SelectionProtocol("10-fold, tree vs XGBoost", 10, None, None, ("dt", "xgb"))
    if args.authors_table is not None:
        from analysis.explain.authors_table import read_authors_table
        from analysis.explain.surrogates import PublishedSource

        authors = read_authors_table(args.authors_table)
        for experiment in sorted(experiments):
            ent = []
            for seed in seeds:
                res = PIPELINES["as-published"].explain_source(  # type: ignore[attr-defined]
                    PublishedSource(authors, experiment), seed=791 + seed, protocol=FAST)
                ent.append(res.entropy or float("nan"))
            print(f"{'authors table, as published, fast':40s} exp{experiment:<21d} entropy "
                  f"{statistics.mean(ent):.3f} (range {min(ent):.3f}-{max(ent):.3f}) nats "
                  f"over seeds {seeds}")
    if args.authors_table is not None and args.ten_fold:
        for experiment in (1, 2):
            start = time.perf_counter()
            pub = PIPELINES["as-published"].explain_source(  # type: ignore[attr-defined]
                PublishedSource(authors, experiment), protocol=ten)
            rmse = ", ".join(f"{k} {v:.3f}" for k, v in pub.selection.items())
            print(f"{'authors table, 10-fold selection':40s} exp{experiment:<21d} CV RMSE "
                  f"{rmse}: {pub.model}, entropy as published {pub.entropy:.3f} nats, "
                  f"{time.perf_counter() - start:.0f} s")
    if args.ten_fold:
        for data in round_data(args.run_dir):
            if args.rules is not None and data.rules != args.rules:
                continue
            start = time.perf_counter()
            pub = PIPELINES["as-published"].explain(data, protocol=ten)
            rmse = ", ".join(f"{k} {v:.3f}" for k, v in pub.selection.items())
            print(f"{'authors pipeline, 10-fold selection':40s} {data.label:24s} CV RMSE "
                  f"{rmse}: {pub.model}, CV R^2 {pub.cv_score:.3f}, entropy as published "
                  f"{pub.entropy:.3f} nats, {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
