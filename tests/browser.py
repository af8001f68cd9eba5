"""Render a report in headless Chromium and read back what the page says about itself."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--virtual-time-budget=10000",
]


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        pytest.skip("Chromium is not installed (Debian package 'chromium'; .ci/run installs it)")
    return exe


def render(index_html: Path) -> dict:
    """DOM after load: image-check result and the section ids present."""
    with tempfile.TemporaryDirectory() as prof:
        r = subprocess.run(
            [
                chromium(),
                *CHROMIUM_FLAGS,
                f"--user-data-dir={prof}",
                "--dump-dom",
                index_html.resolve().as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    dom = r.stdout
    m = re.search(r"id=\"image-check\"[^>]*", dom)
    tag = m.group(0) if m else ""
    ok = re.search(r"data-ok=\"(\w+)\"", tag)
    n = re.search(r"data-images=\"(\d+)\"", tag)
    return {
        "dom": dom,
        "ok": ok.group(1) if ok else None,
        "images": int(n.group(1)) if n else 0,
        "sections": re.findall(r"<section id=\"([^\"]+)\"", dom),
    }
