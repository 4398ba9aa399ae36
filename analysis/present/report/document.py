"""A report's document: HTML and markdown built side by side, figures embedded."""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field

from analysis.tables import Table


@dataclass
class Report:
    """HTML and markdown built side by side."""

    title: str
    html_parts: list[str] = field(default_factory=list)
    md_parts: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    interactive: list[str] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.html_parts.append(f"<h{level}>{html.escape(text)}</h{level}>")
        self.md_parts.append(f"{'#' * level} {text}")

    def text(self, text: str) -> None:
        self.html_parts.append(f"<p>{html.escape(text)}</p>")
        self.md_parts.append(text)

    def table(self, table: Table) -> None:
        self.html_parts.append(table.to_html())
        self.md_parts.append(table.to_markdown())

    def figure(self, caption: str, png_bytes: bytes) -> None:
        data = base64.b64encode(png_bytes).decode()
        n = len(self.figures) + 1
        self.figures.append(caption)
        self.html_parts.append(
            f"<figure id='fig{n}'><img alt='{html.escape(caption, quote=True)}' "
            f"src='data:image/png;base64,{data}'/><figcaption>Figure {n}: "
            f"{html.escape(caption)}</figcaption></figure>")
        self.md_parts.append(f"*Figure {n}: {caption} (in the HTML report)*")

    def interactive_figure(self, caption: str, spec: dict[str, object]) -> None:
        """A plotly figure (a dict of data, layout and frames) drawn in the page; plotly's
        JavaScript is inlined once, so the file still works offline and alone."""
        n = len(self.interactive) + 1
        self.interactive.append(caption)
        payload = json.dumps(spec, allow_nan=False).replace("</", "<\\/")
        self.html_parts.append(
            f"<div class='interactive'><div id='iview{n}' style='height:560px'></div>"
            f"<p class='caption'>Interactive view {n}: {html.escape(caption)} (drag to "
            f"rotate)</p><script>(function(){{var f={payload};Plotly.newPlot('iview{n}',"
            "f.data,f.layout,{responsive:true,displaylogo:false}).then(function(){"
            "if(f.frames)Plotly.addFrames('iview" + str(n) + "',f.frames);});})();"
            "</script></div>")
        self.md_parts.append(f"*Interactive view {n}: {caption} (in the HTML report)*")

    def to_html(self) -> str:
        style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
                 "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;"
                 "padding:2px 8px;text-align:right}td:first-child{text-align:left}"
                 "img{max-width:100%}figure{margin:1em 0}.notes{font-size:90%;color:#444}")
        script = ""
        if self.interactive:
            from plotly.offline import get_plotlyjs

            script = "<script>" + get_plotlyjs() + "</script>"
        return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
                f"{html.escape(self.title)}</title><style>{style}</style>{script}</head><body>"
                f"<h1>{html.escape(self.title)}</h1>" + "\n".join(self.html_parts)
                + "</body></html>\n")

    def to_markdown(self) -> str:
        return f"# {self.title}\n\n" + "\n\n".join(self.md_parts) + "\n"
