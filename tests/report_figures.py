"""What a reader of a report sees: every saved figure audited, the HTML free of raw Markdown.

:func:`audit_figure` walks every visible Axes of a matplotlib Figure, after drawing it, and
lists what a new user could not read (issue 22 §5):

* an axis with numeric tick labels and no unit in brackets in its label (``[nN]``,
  ``[pixel]``; a unitless quantity says ``[1]``); a categorical axis (tick labels that
  are names) needs none;
* an offset or scale text drawn at an axis end (matplotlib's ``1e−10`` above a colorbar):
  the scale belongs in the label;
* a title, suptitle, axis label or tick label that sticks out of the figure (clipped);
* text smaller than :data:`MIN_TEXT_PX` pixels as the report shows the PNG: the font size
  at the saved dpi, scaled down when the PNG is wider than the report's content width
  (:data:`REPORT_CONTENT_PX`, ``brushmap.data.html``'s CSS: 1100 px less the padding).

:func:`audited_savefig` patches :meth:`matplotlib.figure.Figure.savefig` so that every
figure a report writes is audited as it is saved (the report code itself is unchanged);
:func:`raw_markdown` finds Markdown left raw in a rendered page.
"""

from __future__ import annotations

import contextlib
import html as html_mod
import re
from pathlib import Path

import matplotlib.figure

#: the report's content width in CSS pixels (max-width 1100px less 2 × 1em padding)
REPORT_CONTENT_PX = 1068
#: smallest text a reader is asked to read, in CSS pixels at 100 % zoom
MIN_TEXT_PX = 9.0

_UNIT = re.compile(r"\[[^\]]+\]")
_NUMBER = re.compile(r"^[−\-+]?(\d[\d,]*\.?\d*|\.\d+)([eE][−\-+]?\d+)?%?$")


def _numeric(text: str) -> bool:
    t = text.strip()
    return t.startswith("$") or bool(_NUMBER.match(t))


def _ticks(axis):
    """The tick labels drawn on ``axis`` (inside its view limits; both sides)."""
    lo, hi = sorted(axis.get_view_interval())
    tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
    out = []
    for tick in axis.get_major_ticks():
        if not lo - tol <= tick.get_loc() <= hi + tol:
            continue
        out += [t for t in (tick.label1, tick.label2) if t.get_visible() and t.get_text()]
    return out


def _texts(ax):
    yield "title", [ax.title, ax._left_title, ax._right_title]
    yield "x label", [ax.xaxis.label]
    yield "y label", [ax.yaxis.label]
    yield "x tick labels", _ticks(ax.xaxis)
    yield "y tick labels", _ticks(ax.yaxis)
    leg = ax.get_legend()
    if leg is not None and leg.get_visible():
        yield "legend", list(leg.get_texts())
    yield "text", list(ax.texts)


def audit_figure(fig, dpi: float | None = None, name: str = "") -> list[str]:
    """Faults a reader of the report would see in ``fig`` saved at ``dpi`` (module
    docstring), one line per fault and Axes."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    dpi = float(dpi or fig.dpi)
    shown = min(1.0, REPORT_CONTENT_PX / (fig.get_figwidth() * dpi))
    box = fig.bbox
    problems: list[str] = []
    where = name or "figure"

    def check(kind: str, texts, label: str) -> None:
        texts = [t for t in texts if t.get_visible() and t.get_text().strip()]
        if not texts:
            return
        small = min(texts, key=lambda t: t.get_fontsize())
        px = small.get_fontsize() * dpi / 72 * shown
        if px < MIN_TEXT_PX - 1e-9:
            problems.append(f"{where}: {label} {kind} {small.get_text()[:40]!r} is {px:.1f} px")
        for t in texts:
            e = t.get_window_extent(renderer)
            if e.x0 < box.x0 - 1 or e.x1 > box.x1 + 1 or e.y0 < box.y0 - 1 or e.y1 > box.y1 + 1:
                problems.append(f"{where}: {label} {kind} {t.get_text()[:40]!r} is clipped")

    sup = getattr(fig, "_suptitle", None)
    if sup is not None:
        check("suptitle", [sup], "figure")
    for i, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            continue
        label = f"axes {i} ({(ax.get_title() or ax.get_ylabel())[:30]!r})"
        for kind, texts in _texts(ax):
            check(kind, texts, label)
        for axis, xy in ((ax.xaxis, "x"), (ax.yaxis, "y")):
            ticks = [t.get_text() for t in _ticks(axis)]
            if not ticks or not any(_numeric(t) for t in ticks):
                continue  # no tick labels, or categorical ones: the ticks name what they are
            text = axis.label.get_text() if axis.label.get_visible() else ""
            if not _UNIT.search(text):
                problems.append(f"{where}: {label} {xy} label {text!r} has no [unit]")
            off = axis.get_offset_text()
            if off.get_visible() and off.get_text().strip():
                problems.append(f"{where}: {label} {xy} axis shows offset text {off.get_text()!r}")
    return problems


@contextlib.contextmanager
def audited_savefig(problems: list[str], saved: list[str] | None = None):
    """Within the block every :meth:`Figure.savefig` audits its figure into ``problems``
    (and records the file name in ``saved``) before saving it."""
    original = matplotlib.figure.Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        name = Path(str(fname)).name if isinstance(fname, (str, Path)) else "figure"
        problems.extend(audit_figure(self, kwargs.get("dpi"), name))
        if saved is not None:
            saved.append(name)
        return original(self, fname, *args, **kwargs)

    matplotlib.figure.Figure.savefig = savefig
    try:
        yield problems
    finally:
        matplotlib.figure.Figure.savefig = original


def raw_markdown(page: str) -> list[str]:
    """Markdown left raw in the visible text of an HTML page (``<pre>`` blocks, which show
    files as they are, and scripts excepted): pipe-table rules, ``**``, backticks,
    ``#`` headings at a line start."""
    body = re.sub(r"<(pre|script|style)\b.*?</\1>", " ", page, flags=re.S | re.I)
    text = html_mod.unescape(re.sub(r"<[^>]+>", "\n", body))
    found = []
    for pat, what in (
        (r"\|\s*:?-{3,}", "pipe-table rule"),
        (r"\*\*", "bold marker **"),
        (r"`", "backtick"),
        (r"(?m)^\s*#{1,6}\s", "heading marker #"),
    ):
        for m in re.finditer(pat, text):
            found.append(f"{what}: …{text[max(0, m.start() - 30) : m.end() + 30]!r}…")
    return found
