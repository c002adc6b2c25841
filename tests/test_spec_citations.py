"""Every citation of the contracts names a section that docs/spec.md has.

A citation is "docs/spec.md section N" (or the older short form "SPEC N"); N may be a
subsection such as 3.1. The contracts live in the repository, so nothing cites a `SPEC.md`
file, and the word SPEC never stands without a section number.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "docs" / "spec.md"
CITATION = re.compile(r"(?:docs/spec\.md,? section|SPEC(?: section)?) (\d+(?:\.\d+)?)")
BARE = re.compile(r"\bSPEC\b(?! (?:section )?\d)")


def spec_sections() -> set[str]:
    """Section numbers of docs/spec.md: headings such as `## 5. Metrics` or `### 3.1 Arm arrays`."""
    heads = re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", SPEC.read_text(encoding="utf-8"), re.MULTILINE)
    return set(heads)


def cited_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += sorted((ROOT / "src").rglob("*.py")) + sorted((ROOT / "benchmarks").rglob("*.py"))
    return files + [p for p in sorted((ROOT / "tests").glob("*.py")) if p.name != Path(__file__).name]


def test_spec_has_the_numbered_sections_that_short_citations_use() -> None:
    assert spec_sections() >= {"1", "2", "3", "3.1", "4", "5", "6", "7", "8"}
    text = SPEC.read_text(encoding="utf-8")
    records = text[text.index("## 8. Run records") :]
    assert "\n### Fields that differ between identical runs\n" in records  # the last part of section 8
    assert "\n## " not in records[records.index("### Fields that differ") :]


def test_every_citation_names_a_section_of_docs_spec_md() -> None:
    sections = spec_sections()
    unknown, bare, old_file, found = [], [], [], 0
    for path in cited_files():
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            where = f"{path.relative_to(ROOT)}:{n}"
            for number in CITATION.findall(line):
                found += 1
                if number not in sections:
                    unknown.append(f"{where}: section {number}")
            if BARE.search(line):
                bare.append(f"{where}: {line.strip()}")
            if "SPEC.md" in line:
                old_file.append(f"{where}: {line.strip()}")
    assert found >= 40  # the code and docs cite the contracts throughout
    assert not unknown, unknown
    assert not bare, bare
    assert not old_file, old_file


def test_the_checks_catch_a_wrong_citation() -> None:
    sections = spec_sections()
    assert CITATION.findall("see docs/spec.md section 9 and SPEC 3.1") == ["9", "3.1"]
    assert "9" not in sections and "3.1" in sections
    assert BARE.search("decisions beyond SPEC;") and not BARE.search("SPEC 5") and not BARE.search("SPEC section 3")
