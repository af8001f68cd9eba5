"""The HTML report writer, checked in a real browser."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from brushmap.studies.report import Figure, Section, write_report  # noqa: E402
from tests.browser import render  # noqa: E402


def _png(path):
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1])
    fig.savefig(path)
    plt.close(fig)


def test_report_renders_and_reports_broken_images(tmp_path):
    _png(tmp_path / "a.png")
    secs = [
        Section(
            "one",
            "One",
            ("text",),
            (Figure("a.png", "a line"),),
            (("t", pd.DataFrame({"x": [1.0, 2.0]})),),
        ),
        Section("two", "Two", ("more",)),
    ]
    idx = write_report(tmp_path, "Test report", secs)
    r = render(idx)
    assert r["ok"] == "true" and r["images"] == 1
    assert r["sections"] == ["one", "two"]
    # a broken image is seen as broken by the browser check (the check can fail)
    (tmp_path / "a.png").write_bytes(b"not a png")
    r = render(idx)
    assert r["ok"] == "false"


def test_missing_figure_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing"):
        write_report(tmp_path, "x", [Section("s", "S", figures=(Figure("nope.png"),))])
