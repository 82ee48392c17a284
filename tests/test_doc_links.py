"""Every relative link in the README, docs/ and the suites' reports reaches a file that exists, and a `#anchor` a
heading of that file, by GitHub's rule for heading anchors (the docs link each other by section)."""

import functools
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted(ROOT.glob("results/*/*.md"))]
# [text](target), [text](<target>), [text](target "title"); and reference definitions, [name]: target
LINK = re.compile(r"\]\(<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\)|^ {0,3}\[[^\]]+\]:\s*<?([^\s>]+)", re.M)
CODE = re.compile(r"^(```|~~~).*?^\1|`[^`\n]*`", re.S | re.M)  # fenced blocks and inline code hold no links


def heading_anchors(markdown: str) -> set[str]:
    """GitHub's anchors for a page's headings: lower case, punctuation but `-` and `_` dropped, each space a
    hyphen, a repeated heading numbered -1, -2, ..."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    for line in re.sub(r"^(```|~~~).*?^\1", "", markdown, flags=re.S | re.M).splitlines():
        if m := re.match(r" {0,3}#{1,6}\s+(.*?)(?:\s+#+)?\s*$", line):
            slug = re.sub(r"[^\w\- ]", "", m.group(1).replace("`", "").lower()).replace(" ", "-")
            anchors.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
            seen[slug] = seen.get(slug, 0) + 1
    return anchors


@functools.cache
def page_anchors(page: Path) -> set[str]:
    """heading_anchors of a page, read once however many links point into it."""
    return heading_anchors(page.read_text())


def broken_links(page: Path) -> list[str]:
    """The relative links of `page` whose file or heading is not there."""
    broken = []
    for target in (a or b for a, b in LINK.findall(CODE.sub("", page.read_text()))):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path) if path else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in page_anchors(dest.resolve()):
            broken.append(f"{target} (no such heading)")
    return broken


def test_heading_anchors_follow_githubs_rule():
    page = "# Results on `small`\n## Training (2-core CPU, seed 0) ##\n```\n# not a heading\n```\n## Notes\n## Notes\n"
    page += "### dataset_card — a-b\n"
    assert heading_anchors(page) == {
        "results-on-small", "training-2-core-cpu-seed-0", "notes", "notes-1", "dataset_card--a-b"
    }  # fmt: skip


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "other.md").write_text("# A section\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](other.md#a-section) [gone](missing.md) [moved](other.md#b-section) [web](https://x.org/#y)\n"
        '[titled](<lost.md> "a title") `[in code](nowhere.md)` ![picture](other.png)\n\n[ref]: away.md\n'
    )
    assert broken_links(page) == [
        "missing.md (no such file)", "other.md#b-section (no such heading)", "lost.md (no such file)",
        "other.png (no such file)", "away.md (no such file)",
    ]  # fmt: skip


def test_the_docs_links_reach_their_files_and_sections():
    links = sum(len(LINK.findall(CODE.sub("", p.read_text()))) for p in PAGES)
    broken = {str(p.relative_to(ROOT)): b for p in PAGES if (b := broken_links(p))}
    assert len(PAGES) > 10 and links > 50 and not broken, broken
