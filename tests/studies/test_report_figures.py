"""Reports a new user can read (issue 22 §5): every figure a report saves is audited
(:func:`tests.report_figures.audit_figure`: units on every axis, no offset text, nothing
clipped, text large enough at the report's width) and the page holds no raw Markdown.

The rules are checked first on figures made to break them (the audit can fail), then on
the measured-map report (force map, relaxation, creep, steric brush fit) and the
posterior report (cells and a map); the demo is audited in ``tests/studies/test_demo.py``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from brushmap.cli import main
from brushmap.data.output.html import Figure, colorbar, markdown_html, pixel_axes, si_scale
from brushmap.studies.measured_report import drawn_sentence
from tests.conftest import AFM_DIR
from tests.report_figures import audit_figure, audited_savefig, raw_markdown


def _good_figure():
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.5))
    a.plot([0, 1, 2], [1e-10, 2e-10, 3e-10])
    sc, unit = si_scale([3e-10], "N")
    a.lines[0].set_ydata(np.array([1e-10, 2e-10, 3e-10]) * sc)
    a.relim()
    a.autoscale_view()
    a.set_xlabel("time [s]")
    a.set_ylabel(f"force [{unit}]")
    a.set_title("a short title")
    im = b.imshow(np.arange(12.0).reshape(3, 4) * 1e3)
    pixel_axes(b)
    colorbar(fig, im, b, "modulus [Pa]")
    fig.tight_layout()
    return fig


def test_a_readable_figure_passes():
    fig = _good_figure()
    assert audit_figure(fig, 100) == []
    plt.close(fig)


def test_the_audit_finds_what_a_reader_cannot_read():
    # no unit, an offset text (1e-10 over the axis), a clipped title, tiny text
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [1e-10, 3e-10])
    ax.set_xlabel("time")
    ax.set_ylabel("force [N]")
    ax.set_title("a title much too long for this small figure to hold on one line " * 2)
    problems = audit_figure(fig, 100, "bad.png")
    text = "\n".join(problems)
    assert "x label 'time' has no [unit]" in text
    assert "offset text" in text
    assert "is clipped" in text
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(17, 5))  # shown at 1068 px of 1700: 6-pt ticks ≈ 5 px
    ax.plot([0, 1], [0, 1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.tick_params(labelsize=6)
    assert any(" px" in p for p in audit_figure(fig, 100, "wide.png"))
    plt.close(fig)
    # a categorical axis (names as ticks) needs no unit; a unitless quantity says [1]
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.barh([0, 1], [0.2, 0.7])
    ax.set_yticks([0, 1], ["qs_force", "hf_phase"])
    ax.set_xlabel("AUC drop [1]")
    fig.tight_layout()
    assert audit_figure(fig, 100) == []
    plt.close(fig)


def test_si_scale_puts_the_scale_into_the_unit():
    assert si_scale([1.2e-10, 3e-10], "N") == (1e12, "pN")
    assert si_scale([1.2e-9, 2e-9], "N") == (1e9, "nN")
    assert si_scale([2.4e-6], "m") == (1e6, "µm")
    assert si_scale([450.0], "Pa") == (1.0, "Pa")
    assert si_scale([8.2e3], "Pa") == (1e-3, "kPa")
    f, u = si_scale([3e14], "1/m2")  # no prefix for a per-area unit: the power of ten
    assert (f, u) == (1e-12, "1e12 1/m2")
    assert si_scale([np.nan], "rad") == (1.0, "rad")


def test_raw_markdown_is_found_and_markdown_html_leaves_none():
    md = "## Findings\n\n| a | b |\n|---|---|\n| **x** | `y` |\n\nSome *text*.\n"
    assert raw_markdown(f"<p>{md}</p>")
    assert raw_markdown(f"<body>{markdown_html(md)}</body>") == []
    # a file shown as it is (<pre>) may hold what it holds
    assert raw_markdown("<pre># a TOML comment with `ticks`</pre>") == []


def test_the_curves_sentence_says_what_is_drawn():
    four = [Figure(f"curve_y0_x{i}.png") for i in range(4)]
    assert "the approach (and the hold, where there is one) of 4" in drawn_sentence(four, 4)
    assert "the others" not in drawn_sentence(four, 4)
    assert "of 4" in drawn_sentence(four, 16) and "the others" in drawn_sentence(four, 16)
    assert drawn_sentence([], 1).startswith("none of the first 1 is drawn")
    mr = [Figure(f"approach_y0_x{i}.png") for i in range(4)]
    mr += [Figure(f"modulation_y{i // 4}_x{i % 4}.png") for i in range(16)]
    s = drawn_sentence(mr, 16)
    assert "the approach of 4" in s and "the modulation segments of 16" in s


def _audited(argv: list[str], page: Path) -> tuple[list[str], list[str]]:
    problems: list[str] = []
    saved: list[str] = []
    with audited_savefig(problems, saved):
        assert main(argv) == 0
    return problems, saved + raw_markdown(page.read_text(encoding="utf-8"))


def _measured(tmp_path: Path, name: str, files: list[Path], *scene_opts: str):
    if not all(f.is_file() for f in files):
        pytest.skip(f"shared AFM files not found in {AFM_DIR}")
    scene, m, out = tmp_path / f"{name}.toml", tmp_path / f"{name}.nc", tmp_path / name
    argv = ["scene", str(files[0]), "--out", str(scene), "--tip-radius-m", "5e-6", *scene_opts]
    assert main([*argv, "--quiet"]) == 0
    argv = ["read", *map(str, files), "--scene", str(scene), "--out", str(m), "--quiet"]
    assert main(argv) == 0
    problems, rest = _audited(["report", str(m), "--out", str(out)], out / "index.html")
    raw = [r for r in rest if ": …" in r]
    assert not problems, "\n".join(problems)
    assert not raw, "\n".join(raw)
    return out, [r for r in rest if ": …" not in r]


@pytest.mark.parametrize(
    ("name", "files", "opts", "n_figures"),
    [
        ("fd", ["fmt-jpk-fd_map2x2_extracted.jpk-force-map"], (), 7),
        pytest.param(
            "sr",
            ["sr_oocyte_cell1-0001.jpk-force", "sr_oocyte_cell1-0002.jpk-force"],
            (),
            5,
            marks=pytest.mark.slow,
        ),
        ("cc", ["fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"], (), 4),
        pytest.param(
            "st",
            ["fmt-jpk-fd_map2x2_extracted.jpk-force-map"],
            ("--brush-model", "steric"),
            12,
            marks=pytest.mark.slow,
        ),
    ],
)
def test_measured_reports_are_readable(tmp_path, name, files, opts, n_figures):
    out, saved = _measured(tmp_path, name, [AFM_DIR / f for f in files], *opts)
    assert len(saved) == n_figures, saved
    page = (out / "index.html").read_text(encoding="utf-8")
    if name == "sr":  # the hold plot's title names what it draws
        assert "best model" not in page
    assert "first 16 are drawn" not in page and "first 1 are drawn" not in page


@pytest.mark.slow
def test_posterior_report_is_readable(tmp_path):
    m = tmp_path / "map.nc"
    assert main(["simulate-map", "--scene", "cervical", "--shape", "2x3", "--seed", "2",
                 "--out", str(m), "--scheduler", "sync", "--quiet"]) == 0  # fmt: skip
    rep = tmp_path / "rep"
    argv = ["infer", str(m), "--scene", "cervical", "--out", str(tmp_path / "p.nc"),
            "--summary", str(tmp_path / "p.csv"), "--method", "laplace", "--scheduler",
            "sync", "--report", str(rep), "--quiet"]  # fmt: skip
    problems, rest = _audited(argv, rep / "index.html")
    raw = [r for r in rest if ": …" in r]
    saved = [r for r in rest if ": …" not in r]
    assert not problems, "\n".join(problems)
    assert not raw, "\n".join(raw)
    # 6 cells × (pairs, prior vs posterior, PPC) and 4 maps (mean and HDI of λE_b and g)
    assert len(saved) == 6 * 3 + 4, saved
