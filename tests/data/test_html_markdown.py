"""markdown_html: a module's Markdown (the importance study's findings) is rendered, never
shown raw, and everything in it is escaped."""

from __future__ import annotations

from brushmap.data.output.html import Section, markdown_html, write_report


def test_findings_table_and_text_become_html(tmp_path):
    md = (
        "# Channel importance\n\nrun of **8000** cells\n\n"
        "| group | AUC alone |\n|---|---|\n| qs_force_N | 0.71 |\n| hf_* | 0.90 |\n\n"
        "- bullet `x < 1`\n\nAUC 0.93 <script>alert(1)</script>\n"
    )
    h = markdown_html(md)
    assert "|---|" not in h and "**" not in h and "<script>" not in h
    assert h.count("<tr>") == 3 and "<th>group</th>" in h and "<td>hf_*</td>" in h
    assert "<b>8000</b>" in h and "<code>x &lt; 1</code>" in h and "<h3>" in h
    page = write_report(tmp_path, "t", [Section("s", "S", (h,))]).read_text()
    assert "<p><h3>" not in page and "<p><table" not in page
