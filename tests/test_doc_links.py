"""Every relative link in the README, docs/ and the suites' reports reaches a file that exists, and a `#anchor` a
heading of that file, by GitHub's rule for heading anchors (the docs link each other by section)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def heading_anchors(markdown: str) -> set[str]:
    """GitHub's anchors for a page's headings: lower case, punctuation dropped, spaces as hyphens, a repeated
    heading numbered -1, -2, ..."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    for line in FENCE.sub("", markdown).splitlines():
        if m := re.match(r"#{1,6} (.*)", line):
            slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            anchors.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
            seen[slug] = seen.get(slug, 0) + 1
    return anchors


def broken_links(page: Path) -> list[str]:
    """The relative links of `page` whose file or heading is not there."""
    broken = []
    for target in LINK.findall(FENCE.sub("", page.read_text())):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path) if path else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in heading_anchors(dest.read_text()):
            broken.append(f"{target} (no such heading)")
    return broken


def test_heading_anchors_follow_githubs_rule():
    page = "# Results on `small`\n## Training (2-core CPU, seed 0)\n```\n# not a heading\n```\n## Notes\n## Notes\n"
    assert heading_anchors(page) == {"results-on-small", "training-2-core-cpu-seed-0", "notes", "notes-1"}


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "other.md").write_text("# A section\n")
    page = tmp_path / "page.md"
    page.write_text("[ok](other.md#a-section) [gone](missing.md) [moved](other.md#b-section) [web](https://x.org/#y)\n")
    assert broken_links(page) == ["missing.md (no such file)", "other.md#b-section (no such heading)"]


def test_the_docs_links_reach_their_files_and_sections():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted(ROOT.glob("results/*/*.md"))]
    broken = {str(p.relative_to(ROOT)): b for p in pages if (b := broken_links(p))}
    assert len(pages) > 10 and not broken, broken
