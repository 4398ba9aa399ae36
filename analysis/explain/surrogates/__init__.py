"""Surrogate pipelines for the attacker's per-round action, as named strategies.

Each pipeline turns one table of rounds (a rule set, a planner, an experiment) into
SHAP importances, their entropy and the surrogate's validated accuracy:

* the authors' pipeline (docs/authors.md §5) in each of its readings
  (:mod:`.readings`): ``as-published`` exactly, mistakes included (states logged one
  step into the round, SHAP on unscaled rows of a model trained on z-scored ones, the
  last column dropped), then one correction at a time (``without-leak``,
  ``shap-on-training-rows``, ``last-column-kept``, ``twins-once``), all of them at once
  (``all-corrections``), and with a published table the authors' own twin choices
  (``authors-twins``);
* ``racebound``: racebound's own default (a bounded random forest classifier on
  racebound's features, validated on held-out races); docs/results.md says why.
"""

from __future__ import annotations

from analysis.explain.surrogates.as_published import (PUBLISHED, AuthorsPipeline, PublishedSource,
                                                      RunSource, TableSource)
from analysis.explain.surrogates.base import (EXACT, FAST, PROTOCOLS, FitCache, PipelineResult,
                                              RoundData, as_explanation, SelectionProtocol,
                                              SurrogatePipeline, get_protocol)
from analysis.explain.surrogates.racebound import RaceboundDefault
from analysis.explain.surrogates.readings import (ALL_CORRECTIONS, AS_PUBLISHED, AUTHORS_TWINS,
                                                  LAST_COLUMN_KEPT, READINGS, SHAP_ON_TRAINING_ROWS,
                                                  TWINS_ONCE, WITHOUT_LEAK, Reading)

#: name -> pipeline, in report order: every reading of the authors' pipeline (the
#: authors' twin choices only apply when their table is given), then racebound's.
PIPELINES: dict[str, SurrogatePipeline] = {
    p.name: p for p in (*(AuthorsPipeline(r) for r in (*READINGS, AUTHORS_TWINS)),
                        RaceboundDefault())}


__all__ = ["ALL_CORRECTIONS", "AS_PUBLISHED", "AUTHORS_TWINS", "AuthorsPipeline", "as_explanation",
           "EXACT", "FAST", "FitCache", "LAST_COLUMN_KEPT", "PIPELINES", "PROTOCOLS",
           "PUBLISHED", "PipelineResult", "PublishedSource", "RaceboundDefault", "READINGS",
           "Reading", "RoundData", "RunSource", "SHAP_ON_TRAINING_ROWS", "SelectionProtocol",
           "SurrogatePipeline", "TWINS_ONCE", "TableSource", "WITHOUT_LEAK", "get_protocol"]
