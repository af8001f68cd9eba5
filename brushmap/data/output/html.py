"""Self-contained HTML reports: ``DIR/index.html`` with its PNGs beside it.

A report is a list of :class:`Section` (title, paragraphs, figures, tables).
The page has no external resources (no scripts or styles from the network),
so it opens from a lab's file share. A small inline script checks, once the
page has loaded, that every image decoded, and writes the result into the
element ``#image-check`` (``data-ok`` = true/false, ``data-images`` = count):
the browser test reads it back from the DOM.

The one HTML writer of the project: the map reports and the demo
(:mod:`brushmap.studies`) and the posterior report (:mod:`brushmap.inference.report`)
all write through :func:`write_report`, which escapes every text it is given except
the paragraphs a module writes itself (which may hold ``<b>`` and the like).

Figures are shown at their own size (``REPORT_DPI`` pixels an inch, at most the page's
content width, 1068 px): a report's plots are drawn for that width with text of at least
7 pt, every axis labelled with its unit in brackets (``[nN]``, ``[pixel]``, ``[1]`` for a
unitless quantity) and no offset text — the scale goes into the label
(:func:`si_scale`, :func:`colorbar`, :func:`pixel_axes`). ``tests/report_figures.py``
checks every figure a report saves against these rules.
"""

from __future__ import annotations

import html
import re
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from .io import write_text

__all__ = [
    "REPORT_DPI",
    "Figure",
    "Section",
    "colorbar",
    "markdown_html",
    "pixel_axes",
    "si_scale",
    "write_report",
]

#: dots per inch of a report's PNGs: a figure w inches wide is shown w × 100 CSS pixels
REPORT_DPI = 100


@dataclass(frozen=True)
class Figure:
    """A PNG (path relative to the report folder) and its caption."""

    path: str
    caption: str = ""


@dataclass(frozen=True)
class Section:
    """One section of a report; ``key`` is its HTML id (tests look sections up by it)."""

    key: str
    title: str
    paragraphs: tuple[str, ...] = ()
    figures: tuple[Figure, ...] = ()
    tables: tuple[tuple[str, pd.DataFrame], ...] = field(default_factory=tuple)
    #: plain text shown as is (escaped, in a <pre> block), e.g. a scene file
    preformatted: str = ""


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;
max-width:1100px;color:#222;line-height:1.45;padding:0 1em}
h1{font-size:1.6em} h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;
margin-top:2em} figure{display:inline-block;margin:.5em 1em .5em 0;vertical-align:top}
figure img{max-width:100%;border:1px solid #eee} figcaption{font-size:.85em;color:#555;
max-width:520px} table{border-collapse:collapse;font-size:.85em;margin:.5em 0}
.tw{overflow-x:auto;max-width:100%}
td,th{border:1px solid #ddd;padding:.25em .5em;text-align:right} th{background:#f6f6f6}
nav a{margin-right:1em} .meta{color:#666;font-size:.85em}
.pre{background:#f7f7f7;border:1px solid #ddd;padding:.6em;font-size:.78em;overflow-x:auto;
white-space:pre-wrap}
.banner{background:#fdecea;border:2px solid #c62828;color:#8e1c1c;padding:.7em 1em;
margin:1em 0;font-weight:600}
"""

_CHECK = """
<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.every(function (i) { return i.complete && i.naturalWidth > 0; });
  var el = document.getElementById('image-check');
  el.setAttribute('data-ok', ok ? 'true' : 'false');
  el.setAttribute('data-images', String(imgs.length));
  el.textContent = (ok ? 'all ' : 'NOT all ') + imgs.length + ' images loaded';
});
</script>
"""


_BLOCKS = ("<h", "<p>", "<table", "<ul", "<div")


def _inline(text: str) -> str:
    """Escaped text with Markdown's **bold**, *italic* and `code` made HTML."""
    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)
    return re.sub(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])", r"<i>\1</i>", t)


def markdown_html(text: str, heading_level: int = 3) -> str:
    """The Markdown a module writes (headings, paragraphs, bullet lists, pipe tables,
    bold/italic/code) as HTML, every text escaped — so that a report never shows raw
    Markdown (``|---|``, ``**``). Headings start at ``<h{heading_level}>``."""
    out: list[str] = []
    para: list[str] = []
    items: list[str] = []
    rows: list[list[str]] = []

    def flush() -> None:
        if para:
            out.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + "</ul>")
            items.clear()
        if rows:
            head, body = rows[0], rows[1:]
            out.append(
                "<table class='data'><thead><tr>"
                + "".join(f"<th>{_inline(c)}</th>" for c in head)
                + "</tr></thead><tbody>"
                + "".join(
                    "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body
                )
                + "</tbody></table>"
            )
            rows.clear()

    for line in text.splitlines():
        st = line.strip()
        if st.startswith("|") and st.endswith("|"):
            if para or items:
                flush()
            cells = [c.strip() for c in st.strip("|").split("|")]
            if all(re.fullmatch(r":?-{3,}:?", c) for c in cells):
                continue  # the header rule
            rows.append(cells)
            continue
        if rows:
            flush()
        m = re.match(r"(#{1,6})\s+(.*)", st)
        if m:
            flush()
            lvl = min(6, heading_level + len(m.group(1)) - 1)
            out.append(f"<h{lvl}>{_inline(m.group(2))}</h{lvl}>")
        elif re.match(r"[-*]\s+", st):
            if para:
                flush()
            items.append(re.sub(r"^[-*]\s+", "", st))
        elif not st:
            flush()
        else:
            if items:
                flush()
            para.append(st)
    flush()
    return "\n".join(out)


_PREFIXES = {-12: "p", -9: "n", -6: "µ", -3: "m", 0: "", 3: "k", 6: "M", 9: "G"}
#: units that take an SI prefix (the others get a power of ten in the label)
_PREFIXABLE = {"m", "N", "Pa", "s", "Hz", "N/m", "m/s", "Pa s"}


def si_scale(values, unit: str) -> tuple[float, str]:
    """``(factor, unit label)`` to plot ``values`` (in ``unit``) as ``values * factor`` with
    no offset or scale text on the axis: an SI prefix where the unit takes one
    (1.2e-10 N → ``(1e9, "nN")``), else the power of ten in the label
    (3e14 1/m2 → ``(1e-14, "1e14 1/m2")``). A unitless quantity is ``"1"``; values of
    order 1 (or none finite) keep their unit."""
    import numpy as np

    v = np.abs(np.asarray(values, dtype=float))
    v = v[np.isfinite(v) & (v > 0)]
    unit = unit or "1"
    if v.size == 0:
        return 1.0, unit
    k = int(np.floor(np.log10(float(np.max(v))) / 3) * 3)
    if unit in _PREFIXABLE:
        k = min(max(k, -12), 9)
        return 10.0**-k, _PREFIXES[k] + unit
    if 1e-2 <= float(np.max(v)) < 1e4:  # plain numbers read best
        return 1.0, unit
    return 10.0**-k, f"1e{k} {unit}" if unit != "1" else f"1e{k}"


def colorbar(fig, mappable, ax, label: str, **kwargs):
    """A colorbar with ``label`` (which carries the unit, e.g. ``"force [nN]"``) and plain
    tick labels: no offset text drawn over it (scale the data with :func:`si_scale`).

    Beside a map (an Axes holding an image) the colorbar is as tall as the drawn map, also
    for a map of one row; ``kwargs`` go to :meth:`matplotlib.figure.Figure.colorbar`
    otherwise."""
    from matplotlib.ticker import ScalarFormatter

    if getattr(ax, "images", None):
        cb = fig.colorbar(mappable, cax=ax.inset_axes([1.04, 0.0, 0.05, 1.0]))
    else:
        cb = fig.colorbar(mappable, ax=ax, **kwargs)
    cb.set_label(label, fontsize=8)
    fmt = ScalarFormatter(useOffset=False)
    fmt.set_scientific(False)
    axis = cb.ax.yaxis if cb.orientation == "vertical" else cb.ax.xaxis
    axis.set_major_formatter(fmt)
    cb.ax.tick_params(labelsize=7)
    return cb


def pixel_axes(ax, what: str = "pixel") -> None:
    """Label a map's axes ``x [pixel]``/``y [pixel]`` with integer ticks."""
    from matplotlib.ticker import MaxNLocator

    ax.set_xlabel(f"x [{what}]", fontsize=8)
    ax.set_ylabel(f"y [{what}]", fontsize=8)
    ny, nx = ax.images[0].get_array().shape[:2] if ax.images else (99, 99)
    for axis, n in ((ax.xaxis, nx), (ax.yaxis, ny)):
        if n <= 8:  # every index of a small map (a locator would put ticks between them)
            axis.set_ticks(range(n))
        else:
            axis.set_major_locator(MaxNLocator(integer=True, nbins=6))
    ax.tick_params(labelsize=7)


def _table_html(df: pd.DataFrame) -> str:
    return df.to_html(
        index=False, float_format=lambda x: f"{x:.4g}", border=0, classes="data", escape=True
    )


def write_report(
    out_dir: str | Path,
    title: str,
    sections: list[Section],
    *,
    meta: str = "",
    banners: tuple[str, ...] = (),
) -> Path:
    """Write ``out_dir/index.html`` (atomically); figures must already be in ``out_dir``.

    ``banners`` are warnings shown at the top of the page, above every section, in
    an element ``#warnings`` (one ``p.banner`` each; plain text, escaped).

    Raises
    ------
    FileNotFoundError
        A figure named by a section is missing (a report never links a broken image).
    """
    out = Path(out_dir)
    for s in sections:
        for f in s.figures:
            if not (out / f.path).is_file():
                raise FileNotFoundError(f"{out / f.path}: figure for section {s.key!r} missing")
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p class='meta'>{html.escape(meta)}</p>" if meta else "",
        (
            "<div id='warnings'>"
            + "".join(f"<p class='banner'>{html.escape(b)}</p>" for b in banners)
            + "</div>"
        )
        if banners
        else "",
        "<nav>"
        + "".join(f"<a href='#{s.key}'>{html.escape(s.title)}</a>" for s in sections)
        + "</nav>",
    ]
    for s in sections:
        parts.append(f"<section id='{html.escape(s.key)}'><h2>{html.escape(s.title)}</h2>")
        # paragraphs are trusted, own text; a block of HTML (markdown_html) is not wrapped
        parts += [p if p.lstrip().startswith(_BLOCKS) else f"<p>{p}</p>" for p in s.paragraphs]
        for f in s.figures:
            parts.append(
                f"<figure><img src='{html.escape(f.path)}' alt='{html.escape(f.caption)}'>"
                f"<figcaption>{html.escape(f.caption)}</figcaption></figure>"
            )
        for cap, df in s.tables:
            parts.append(f"<h3>{html.escape(cap)}</h3><div class='tw'>{_table_html(df)}</div>")
        if s.preformatted:
            parts.append(f"<pre class='pre'>{html.escape(s.preformatted)}</pre>")
        parts.append("</section>")
    parts.append("<p id='image-check' data-ok='pending'>checking images…</p>")
    parts.append(_CHECK + "</body></html>")
    path = out / "index.html"
    write_text("\n".join(parts), path)
    return path
