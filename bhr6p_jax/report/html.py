"""One self-contained HTML page: inline CSS, images as base64 PNG (or GIF) data URIs, no scripts."""
from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any, Sequence

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.85em; color: #555; }
.note { background: #fff6d6; border-left: 4px solid #e0a800; padding: 0.5em 0.8em; margin: 0.8em 0; }
.meta { color: #666; font-size: 0.85em; }
"""


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x) for x in v)
    return str(v)


class Page:
    """Blocks appended in order; :meth:`render` returns the page."""

    def __init__(self, title: str):
        self.title = title
        self.parts: list[str] = []

    def h2(self, text: str):
        self.parts.append(f"<h2>{html.escape(text)}</h2>")

    def p(self, text: str, cls: str | None = None):
        c = f' class="{cls}"' if cls else ""
        self.parts.append(f"<p{c}>{html.escape(text)}</p>")

    def note(self, text: str):
        self.parts.append(f'<div class="note">{html.escape(text)}</div>')

    def table(self, head: Sequence[str], rows: Sequence[Sequence[Any]]):
        h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(fmt(x))}</td>" for x in r) + "</tr>" for r in rows)
        self.parts.append(f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>")

    def image(self, path: Path, alt: str, caption: str = ""):
        """A PNG, or an animated GIF, embedded."""
        mime = "image/gif" if Path(path).suffix.lower() == ".gif" else "image/png"
        data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self.parts.append(f'<figure><img src="data:{mime};base64,{data}" alt="{html.escape(alt)}">{cap}</figure>')

    def render(self) -> str:
        return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
                f"<title>{html.escape(self.title)}</title><style>{CSS}</style></head><body>"
                f"<h1>{html.escape(self.title)}</h1>" + "\n".join(self.parts) + "</body></html>\n")
