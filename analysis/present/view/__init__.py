"""``racebound view``: a live, offline web viewer over a sample store.

Layers: :mod:`.source` reads a store read-only (and a run directory's exploration
records); :mod:`.model` turns rows into plain data (explorations, estimates, comparisons);
:mod:`analysis.present.plotly` builds plotly figure specifications as dicts (the static
report draws with them too); :mod:`analysis.present.replay` re-runs a sample's race (the
report's edge cases too); :mod:`.app` maps requests to responses;
:mod:`.transport` is the HTTP server; ``static/`` holds the page. The command is
:mod:`analysis.cli.view`; the errors are :class:`analysis.errors.ViewError`'s.
"""
