"""The docs stay true to the tree: every script, image and page they cite exists, every
figure they cite names the script or command that makes it (issue 22 §4), and the README
stays a front page (≤ 250 lines, two quick-start commands).

Decision (what "a figure the docs cite" is): a section of a page — the text under a
heading down to the next heading — that holds an image (``![..](..)``) or a table with a
measured number in its body (a decimal, a percentage, a power of ten, a time). Such a
section names what produces it (a ``benchmarks/`` script, a ``brushmap`` command, a test
file or ``python -m pytest``), itself or in an enclosing section (the page's text before
its first heading included: "Regenerate: ..." at the top of a page covers the page).
"""

from __future__ import annotations

import re
import subprocess
import sys
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_cited_scripts_images_and_pages_exist():
    missing = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for m in re.finditer(r"benchmarks/[\w./-]+\.(?:py|sh)", text):
            if not (ROOT / m.group(0)).is_file():
                missing.append(f"{page.name}: {m.group(0)}")
        for m in re.finditer(r"\]\(([^)#\s]+\.(?:png|md|csv))\)", text):
            target = (page.parent / m.group(1)).resolve()
            if not target.is_file():
                missing.append(f"{page.name}: {m.group(1)}")
    assert not missing, "cited but missing: " + ", ".join(missing)


def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    assert "import brushmap" in text and "## Quick start" in text


#: a producing command: a benchmark script, a brushmap command, a test file, pytest
_PRODUCER = re.compile(
    r"benchmarks/[\w./-]+\.(?:py|sh)|\bbrushmap (?:bench )?[a-z][a-z-]*|tests/[\w/]+\.py"
    r"|python -m pytest"
)
#: a measured number in a table cell: 0.68, 12 %, 3.2e-8, 5.6e+04, 91 s, 2.5×
_MEASURED = re.compile(r"\d\.\d|\d\s?%|\de[−+-]?\d|\d\s?(?:s|ms|µs|min|×)(?![\w])")
_RULE = re.compile(r"\|?[\s:|-]+\|?")


def _sections(text: str) -> list[tuple[int, str, str]]:
    """(heading level, heading, body) of every section; level 0 is the page's top."""
    out = [[0, "(top of page)", []]]
    fence = False
    for line in text.splitlines():
        if line.startswith("```"):
            fence = not fence
        m = None if fence else re.match(r"(#{1,6})\s+(.*)", line)
        if m:
            out.append([len(m.group(1)), m.group(2), []])
        out[-1][2].append(line)
    return [(lvl, head, "\n".join(body)) for lvl, head, body in out]


def _cites_figure(body: str) -> bool:
    if re.search(r"!\[[^\]]*\]\([^)]+\)", body):
        return True
    rows = [ln.strip() for ln in body.splitlines() if ln.strip().startswith("|")]
    rows = [r for r in rows if not _RULE.fullmatch(r)]
    return any(_MEASURED.search(r) for r in rows[1:])  # the header row names, not measures


def uncovered_sections(text: str) -> list[str]:
    """Headings of the sections of a page that cite a figure and name no producer (module
    docstring)."""
    missing, stack = [], []  # stack: (level, names a producer) of the enclosing sections
    for lvl, head, body in _sections(text):
        while stack and stack[-1][0] >= lvl:
            stack.pop()
        names = bool(_PRODUCER.search(body))
        if _cites_figure(body) and not names and not any(n for _, n in stack):
            missing.append(head)
        stack.append((lvl, names))
    return missing


def test_the_coverage_rule_can_fail():
    page = "# A page\n\n## Speed\n\n| route | time |\n|---|---|\n| exact | 0.26 s |\n"
    assert uncovered_sections(page) == ["Speed"]
    assert uncovered_sections(page + "\nFrom `python benchmarks/bench_x.py`.\n") == []
    assert uncovered_sections("Regenerate: `brushmap bench accuracy`.\n" + page) == []
    # a table of names (no measured number) and a code block are not figures
    assert uncovered_sections("## T\n\n| a | b |\n|---|---|\n| Eq. 17 | §10 |\n") == []
    assert uncovered_sections("## I\n\n![fig](img/x.png)\n") == ["I"]


def test_every_figure_the_docs_cite_names_its_script():
    missing = [
        f"{page.name}: {head}"
        for page in sorted((ROOT / "docs").glob("*.md"))
        for head in uncovered_sections(page.read_text(encoding="utf-8"))
    ]
    assert not missing, "sections with figures but no script or command: " + "; ".join(missing)


@cache
def _commands() -> frozenset[str]:
    """The CLI's commands and bench subcommands, from its own ``--help``."""
    names = set()
    for argv in ([], ["bench"]):
        r = subprocess.run(
            [sys.executable, "-m", "brushmap", *argv, "--help"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=True,
        )
        block = r.stdout.split("positional arguments:", 1)[1].split("options:", 1)[0]
        names |= {m.group(1) for m in re.finditer(r"(?m)^    ([a-z][a-z-]*)", block)}
    return frozenset(names)


def test_named_commands_exist():
    known = _commands()
    assert {"demo", "read", "infer", "report", "accuracy"} <= known
    wrong = []
    for page in PAGES:
        for m in re.finditer(
            r"`brushmap (bench )?([a-z][a-z-]*)", page.read_text(encoding="utf-8")
        ):
            if m.group(2) not in known:
                wrong.append(f"{page.name}: brushmap {m.group(1) or ''}{m.group(2)}")
    assert not wrong, "commands that do not exist: " + ", ".join(wrong)


def _image_citations(page: Path) -> dict[str, bool]:
    """docs-relative image path → whether a section citing it (as an image, a link or a
    path in the text) or an enclosing one names a producer."""
    out: dict[str, bool] = {}
    stack: list[tuple[int, bool]] = []
    for lvl, _head, body in _sections(page.read_text(encoding="utf-8")):
        while stack and stack[-1][0] >= lvl:
            stack.pop()
        names = bool(_PRODUCER.search(body))
        covered = names or any(n for _, n in stack)
        refs = [m.group(1) for m in re.finditer(r"\]\(([^)#\s]+\.png)\)", body)]
        refs += [m.group(0) for m in re.finditer(r"(?<![\w/(])docs/[\w/.-]+\.png", body)]
        for ref in refs:
            base = ROOT if ref.startswith("docs/") else page.parent
            target = (base / ref).resolve()
            if target.is_relative_to(ROOT / "docs"):
                key = target.relative_to(ROOT / "docs").as_posix()
                out[key] = out.get(key, False) or covered
        stack.append((lvl, names))
    return out


def test_every_docs_image_is_cited_by_a_section_naming_its_maker():
    images = sorted(
        p.relative_to(ROOT / "docs").as_posix()
        for p in [*(ROOT / "docs").glob("*.png"), *(ROOT / "docs" / "img").glob("*.png")]
    )
    cited: dict[str, bool] = {}
    for page in PAGES:
        for key, covered in _image_citations(page).items():
            cited[key] = cited.get(key, False) or covered
    uncited = [i for i in images if i not in cited]
    assert not uncited, "images in docs/ that no page cites: " + ", ".join(uncited)
    unmade = [i for i in images if not cited[i]]
    assert not unmade, "images cited with no script or command beside them: " + ", ".join(unmade)
