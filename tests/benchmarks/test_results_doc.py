"""docs/results.md's suite tables are the committed reports' tables: the tool copies them into its marked regions
and leaves the rest of the page alone, and the page in the repository is up to date."""

from pathlib import Path

import pytest

from benchmarks.results_doc import DOC, README, RESULTS, main, update

REPORT = """# Main result (paper Table 1)

`fiptr-bench --suite main --preset small`; test split.

| entry | VPQ near |
|---|---|
| fiptr | 25.9 ± 0.6 |

Not retrained, the same config as another suite's run: fiptr is `small-main/runs/fiptr/seed0`.

![IoU and VPQ against the horizon](horizon.png)

| a second table | is not copied |
"""

BEFORE = "# Results\n\nSome prose, kept as it is.  \n\n"
AFTER = "\nMore prose.\n<!-- other comment -->\n| a table outside the regions | stays |\n"


def folder(tmp_path: Path, region: str) -> tuple[Path, Path]:
    (tmp_path / "results" / "x").mkdir(parents=True)
    (tmp_path / "results" / "x" / "RESULTS.md").write_text(REPORT)
    doc = tmp_path / "results.md"
    doc.write_text(f"{BEFORE}<!-- results: x -->\n{region}<!-- /results -->\n{AFTER}")
    return doc, tmp_path / "results"


def test_a_stale_region_becomes_the_reports_table_and_note_and_nothing_else_changes(tmp_path, capsys):
    doc, results = folder(tmp_path, "| entry | VPQ near |\n|---|---|\n| fiptr | 11.0 |\n")
    assert main(["--check", "--doc", str(doc), "--results", str(results)]) == 1
    assert "the region of x is stale" in capsys.readouterr().err
    assert "11.0" in doc.read_text()  # --check writes nothing

    assert update(doc, results) == ["x"]
    table = "| entry | VPQ near |\n|---|---|\n| fiptr | 25.9 ± 0.6 |\n"
    note = "Not retrained, the same config as another suite's run: fiptr is `small-main/runs/fiptr/seed0`.\n"
    region = f"<!-- results: x -->\n\n{table}\n{note}\n<!-- /results -->\n"
    assert doc.read_bytes() == f"{BEFORE}{region}{AFTER}".encode()
    assert (
        update(doc, results, check=True) == [] and main(["--check", "--doc", str(doc), "--results", str(results)]) == 0
    )


def test_a_region_without_its_end_or_report_is_an_error_naming_it(tmp_path, capsys):
    doc, results = folder(tmp_path, "")
    doc.write_text(doc.read_text().replace("<!-- /results -->\n", ""))
    with pytest.raises(ValueError, match="the region of x has no"):
        update(doc, results, check=True)
    doc.write_text("<!-- results: y -->\n<!-- /results -->\n")
    with pytest.raises(SystemExit) as e:
        main(["--doc", str(doc), "--results", str(results)])
    assert e.value.code == 2 and "y/RESULTS.md" in capsys.readouterr().err


def test_a_region_may_name_another_report_of_a_folder_but_none_outside_the_results(tmp_path):
    doc, results = folder(tmp_path, "")
    (results / "x" / "OTHER.md").write_text("# Other\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    doc.write_text("<!-- results: x/OTHER.md -->\n<!-- /results -->\n")
    assert update(doc, results) == ["x/OTHER.md"]
    assert doc.read_text() == "<!-- results: x/OTHER.md -->\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n<!-- /results -->\n"
    (tmp_path / "secret.md").write_text("| stolen |\n")
    doc.write_text("<!-- results: ../secret.md -->\n<!-- /results -->\n")
    with pytest.raises(ValueError, match=r"the region of \.\./secret\.md names a report outside"):
        update(doc, results)
    assert "stolen" not in doc.read_text()


def test_the_repositorys_results_page_and_readme_match_the_committed_reports():
    for page in (DOC, README):
        assert "<!-- results: small-main -->" in page.read_text(), page
        assert update(page, RESULTS, check=True) == [], f"{page}: run python -m benchmarks.results_doc"
