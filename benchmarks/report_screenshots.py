"""Screenshots of the reports as a reader sees them (docs/reports.md, issue 22 §5).

Makes each report on small built-in data — the measured force map and two
stress-relaxation curves of ``../shared/data/afm/`` (``brushmap scene``, ``read``,
``report``), the posterior report of a 2×3 simulated map (``brushmap infer --method
laplace --report``) and the quick demo (``brushmap demo --quick``) — and takes a headless
Chromium screenshot of one section of each at the report's width (1150 px window: the
page's 1100 px column), cropped below the section and stored as a 256-colour PNG:

    PYTHONPATH=. python benchmarks/report_screenshots.py --out docs/img [--work DIR]

writes ``report_demo_map.png``, ``report_measured_curves.png``,
``report_relaxation_hold.png`` and ``report_posterior_cell.png``. A section is shown by
writing a copy of the report's ``index.html`` that keeps only it (``_shot.html`` beside
the original, so its images resolve; removed afterwards).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
AFM = ROOT.parent / "shared" / "data" / "afm"
WIDTH = 1150
MAX_HEIGHT = 1500
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--virtual-time-budget=10000",
]


def brushmap(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "brushmap", *args], check=True, cwd=ROOT)


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("report_screenshots: Chromium is not installed")
    return exe


def section_shot(index: Path, keys: list[str], png: Path, max_height: int = MAX_HEIGHT) -> None:
    """Screenshot of the sections ``keys`` of the report ``index`` (everything else of the
    body dropped), cropped to the drawn part, at most ``max_height`` px tall."""
    page = index.read_text(encoding="utf-8")
    head, body = page.split("<body>", 1)
    kept = [
        m.group(0)
        for m in re.finditer(r"<section id='([^']+)'>.*?</section>", body, flags=re.S)
        if m.group(1) in keys
    ]
    if len(kept) != len(keys):
        raise SystemExit(f"report_screenshots: {index} lacks a section of {keys}")
    shot = index.parent / "_shot.html"
    shot.write_text(head + "<body>" + "\n".join(kept) + "</body></html>", encoding="utf-8")
    with tempfile.TemporaryDirectory() as prof:
        subprocess.run(
            [
                chromium(),
                *FLAGS,
                f"--user-data-dir={prof}",
                f"--screenshot={png}",
                f"--window-size={WIDTH},{max_height + 400}",
                shot.resolve().as_uri(),
            ],
            check=True,
            capture_output=True,
            timeout=180,
        )
    shot.unlink()
    img = Image.open(png).convert("RGB")
    rows = np.nonzero((np.asarray(img.convert("L")) < 250).any(axis=1))[0]
    bottom = min(int(rows.max()) + 12 if rows.size else img.height, max_height)
    img.crop((0, 0, WIDTH, bottom)).quantize(colors=256).save(png, optimize=True)
    print(f"{png}: {WIDTH} x {bottom} px", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    p.add_argument("--work", type=Path, help="folder for the reports (default: a temporary one)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    work = args.work or Path(tempfile.mkdtemp(prefix="report_shots_"))
    work.mkdir(parents=True, exist_ok=True)
    w = str(work)
    fmap = AFM / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
    sr = [str(AFM / f"sr_oocyte_cell1-000{i}.jpk-force") for i in (1, 2)]
    brushmap("scene", str(fmap), "--out", f"{w}/fm.toml", "--tip-radius-m", "5e-6", "--quiet")
    brushmap("read", str(fmap), "--scene", f"{w}/fm.toml", "--out", f"{w}/fm.nc", "--quiet")
    brushmap("report", f"{w}/fm.nc", "--out", f"{w}/fm")
    section_shot(work / "fm" / "index.html", ["curves"], args.out / "report_measured_curves.png")
    brushmap("scene", sr[0], "--out", f"{w}/sr.toml", "--tip-radius-m", "5e-6", "--quiet")
    brushmap("read", *sr, "--scene", f"{w}/sr.toml", "--out", f"{w}/sr.nc", "--quiet")
    brushmap("report", f"{w}/sr.nc", "--out", f"{w}/sr")
    section_shot(
        work / "sr" / "index.html", ["curves"], args.out / "report_relaxation_hold.png", 1250
    )
    brushmap("simulate-map", "--scene", "cervical", "--shape", "2x3", "--seed", "2",
             "--out", f"{w}/map.nc", "--scheduler", "sync", "--quiet")  # fmt: skip
    brushmap("infer", f"{w}/map.nc", "--scene", "cervical", "--out", f"{w}/p.nc",
             "--summary", f"{w}/p.csv", "--method", "laplace", "--scheduler", "sync",
             "--report", f"{w}/post", "--quiet")  # fmt: skip
    section_shot(
        work / "post" / "index.html", ["cell-figures"], args.out / "report_posterior_cell.png"
    )
    brushmap("demo", "--quick", "--out", f"{w}/demo", "--quiet")
    section_shot(
        work / "demo" / "index.html", ["map", "mapping-index"], args.out / "report_demo_map.png"
    )
    if args.work is None:
        shutil.rmtree(work)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
