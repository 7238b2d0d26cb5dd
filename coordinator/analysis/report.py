"""One self-contained HTML page with the reproduction's key numbers and figures.

`write_report` embeds every figure as a base64 data URI (PNG; an SVG given alone is embedded as
an SVG data URI), uses inline CSS only, no scripts and no external resources, so the page reads
offline as a single file.
"""
from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Sequence

_CSS = """
body { font-family: "DejaVu Serif", Georgia, "Times New Roman", serif; color: #1a1a1a;
       max-width: 1180px; margin: 2em auto; padding: 0 1.5em; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; margin-top: 1.8em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; }
.notes p { margin: 0.5em 0; }
table.numbers { border-collapse: collapse; margin: 0.8em 0; font-size: 0.95em; }
table.numbers th, table.numbers td { border: 1px solid #bbb; padding: 0.3em 0.8em;
       text-align: left; vertical-align: top; }
table.numbers th { background: #f0f0f0; }
table.numbers td.value { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace;
       white-space: pre-wrap; }
figure { margin: 1.5em 0 2.2em 0; page-break-inside: avoid; }
figure img { max-width: 100%; height: auto; border: 1px solid #e4e4e4; }
figcaption { font-size: 0.95em; margin-top: 0.5em; }
figcaption .num { font-weight: bold; }
.missing { color: #a00; font-style: italic; }
"""

_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg",
         ".jpeg": "image/jpeg", ".gif": "image/gif"}


def _image_source(path: Path) -> tuple[Path, str] | None:
    """The file to embed for `path` and its MIME type: the PNG sibling of an SVG if there is one."""
    path = Path(path)
    candidates = [path]
    if path.suffix.lower() != ".png":
        candidates.insert(0, path.with_suffix(".png"))
    for c in candidates:
        if c.is_file() and c.suffix.lower() in _MIME:
            return c, _MIME[c.suffix.lower()]
    return None


def data_uri(path: Path) -> str:
    """`data:<mime>;base64,...` for an image file."""
    found = _image_source(Path(path))
    if found is None:
        raise FileNotFoundError(path)
    src, mime = found
    return f"data:{mime};base64,{base64.b64encode(src.read_bytes()).decode('ascii')}"


def _paragraphs(text: str) -> str:
    parts = [p.strip() for p in text.replace("\r\n", "\n").split("\n\n")]
    return "\n".join("<p>" + html.escape(p).replace("\n", "<br>\n") + "</p>" for p in parts if p)


def write_report(out_dir: Path, figures: Sequence[tuple[str, Path]],
                 numbers: Sequence[tuple[str, str]], title: str, notes: str = "",
                 figures_first: bool = False) -> Path:
    """Write `out_dir/report.html` and return its path.

    figures: (caption, image path) in page order; the PNG is embedded (for an .svg path its .png
    sibling if present, else the SVG itself). numbers: (name, value) rows of the key-number table.
    title: page heading. notes: free text under the title (blank lines separate paragraphs).
    figures_first: the figures before the table of numbers (a study's page opens with its claims).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    esc = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{esc(title)}</h1>",
    ]
    if notes:
        parts.append(f'<div class="notes">{_paragraphs(notes)}</div>')
    table = ["<h2>Key numbers</h2>"]
    if numbers:
        table.append('<table class="numbers">')
        table.append("<thead><tr><th>quantity</th><th>value</th></tr></thead><tbody>")
        for name, value in numbers:
            table.append(f'<tr><td>{esc(str(name))}</td><td class="value">{esc(str(value))}</td></tr>')
        table.append("</tbody></table>")
    else:
        table.append("<p><em>(no numbers)</em></p>")
    figs = ["<h2>Figures</h2>"]
    for i, (caption, path) in enumerate(figures, 1):
        cap = esc(str(caption))
        figs.append(f'<figure id="figure-{i}">')
        try:
            uri = data_uri(Path(path))
            alt = esc(str(caption).split(".")[0][:120], quote=True)
            figs.append(f'<img src="{uri}" alt="{alt}">')
        except FileNotFoundError:
            figs.append(f'<p class="missing">missing figure file: {esc(Path(path).name)}</p>')
        # a caption naming the paper's figure ("Fig. 5: ...") is numbered by it, not twice
        num = "" if str(caption).startswith("Fig.") else f'<span class="num">Figure {i}.</span> '
        figs.append(f'<figcaption>{num}{cap}</figcaption>')
        figs.append("</figure>")
    parts += figs + table if figures_first else table + figs
    parts += ["</body>", "</html>", ""]
    out = out_dir / "report.html"
    out.write_text("\n".join(parts), encoding="utf-8")
    return out
