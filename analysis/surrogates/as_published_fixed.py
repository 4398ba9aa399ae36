"""The authors' pipeline with its mistake fixed: SHAP on the z-scored rows the model was
trained on, and no column dropped. The fitted model is the very one of ``as-published``
(shared through the fit cache), so the two readings differ only in the explanation."""

from __future__ import annotations

from .as_published import AsPublished


class AsPublishedFixed(AsPublished):
    name = "as-published-fixed"
    description = ("the authors' model, SHAP on the z-scored inputs it was trained on, every "
                   "column kept")
    raw_rows = False
    drop_last = False
