"""``racebound view``: a live, offline web viewer over a sample store.

Layers: :mod:`.source` reads a store read-only (and a run directory's exploration
records); :mod:`.model` turns rows into plain data (explorations, estimates, comparisons);
:mod:`.figures` builds plotly figure specifications as dicts (also used by the static
report); :mod:`.replay` re-runs a sample's race; :mod:`.app` maps requests to responses;
:mod:`.transport` is the HTTP server; ``static/`` holds the page. The command is
:mod:`analysis.cli.view`; the errors are :class:`analysis.errors.ViewError`'s.
"""
