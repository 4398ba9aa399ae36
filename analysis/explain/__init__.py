"""Explanations: surrogate models of recorded races, their SHAP importances and the
maths on them (entropy, top features, aggregations), the authors' per-round table and
the surrogate pipelines. Nothing here runs a race or draws a page."""
