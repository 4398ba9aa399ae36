"""Presentation: the static report (:mod:`.report`) and the live viewer (:mod:`.view`)
on one exploration view (:mod:`.exploration`), one race replay (:mod:`.replay`) and one
set of Plotly figure specifications (:mod:`.plotly`)."""
