"""Surrogate pipelines for the attacker's per-round action, as named strategies.

Each pipeline turns one table of rounds (a rule set, a planner, an experiment) into
SHAP importances, their entropy and the surrogate's validated accuracy:

* ``as-published``: the authors' pipeline exactly (AUTHORS_RULES.md section 5),
  including its mistake (SHAP on unscaled rows of a model trained on z-scored ones)
  and its dropped last column;
* ``as-published-fixed``: the same model, SHAP on the inputs it was trained on, no
  column dropped;
* ``racebound``: racebound's own default (a bounded random forest classifier on
  racebound's features, validated on held-out races); docs/results.md says why.
"""

from __future__ import annotations

from .as_published import AsPublished
from .as_published_fixed import AsPublishedFixed
from .base import (EXACT, FAST, PROTOCOLS, FitCache, PipelineResult, RoundData, as_explanation,
                   SelectionProtocol, SurrogatePipeline, get_protocol)
from .racebound import RaceboundDefault

#: name -> pipeline, in report order.
PIPELINES: dict[str, SurrogatePipeline] = {
    p.name: p for p in (AsPublished(), AsPublishedFixed(), RaceboundDefault())}


__all__ = ["AsPublished", "AsPublishedFixed", "as_explanation", "EXACT", "FAST", "FitCache", "PIPELINES",
           "PROTOCOLS", "PipelineResult", "RaceboundDefault", "RoundData",
           "SelectionProtocol", "SurrogatePipeline", "get_protocol"]
