"""The user's pages keep every figure: README.md and docs/ are checked against the figures the
README carried before it became a user's page, and for the words that belong to no user's page.

The README once held every measurement inline; they moved to docs/results.md (and docs/log.md), and a
figure lost in that move would be a result silently dropped. So each decimal number of that README,
captured below, must still appear in README.md or a page under docs/. The pages also must not speak of
how the work was organised, and name the papers by their titles.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Every distinct decimal number of README.md as it stood on 2026-12-24 (434 lines), before its
# figures moved to docs/results.md. Tokenised with NUMBER below, so "15.0.6" gives "15.0".
OLD_README_FIGURES = """
    0.000 0.0002 0.0005 0.005 0.014 0.017 0.019 0.02 0.020 0.025 0.026 0.035 0.040 0.046 0.05 0.050
    0.059 0.061 0.063 0.069 0.07 0.070 0.075 0.079 0.080 0.085 0.088 0.095 0.1 0.100 0.103 0.105
    0.107 0.113 0.114 0.119 0.121 0.124 0.137 0.140 0.142 0.143 0.150 0.155 0.156 0.165 0.168 0.170
    0.175 0.185 0.186 0.190 0.193 0.199 0.2 0.200 0.204 0.209 0.212 0.218 0.219 0.220 0.228 0.23
    0.232 0.235 0.236 0.240 0.241 0.25 0.250 0.255 0.256 0.260 0.261 0.264 0.265 0.27 0.282 0.289
    0.290 0.293 0.295 0.300 0.304 0.313 0.315 0.32 0.324 0.325 0.330 0.340 0.353 0.356 0.362 0.367
    0.37 0.380 0.382 0.387 0.390 0.393 0.395 0.4 0.40 0.408 0.41 0.42 0.425 0.430 0.442 0.45 0.456
    0.461 0.472 0.480 0.483 0.5 0.508 0.510 0.513 0.532 0.535 0.543 0.559 0.57 0.572 0.573 0.574
    0.578 0.590 0.599 0.6 0.60 0.614 0.622 0.63 0.640 0.645 0.651 0.667 0.669 0.670 0.684 0.685 0.686
    0.690 0.700 0.710 0.733 0.74 0.748 0.75 0.76 0.77 0.771 0.783 0.791 0.80 0.81 0.811 0.840 0.847
    0.849 0.85 0.850 0.855 0.856 0.857 0.86 0.860 0.865 0.87 0.875 0.880 0.883 0.884 0.885 0.891
    0.893 0.90 0.901 0.906 0.915 0.92 0.920 0.930 0.940 0.943 0.945 0.95 0.961 0.98 0.998 1.0 1.00
    1.000 1.02 1.022 1.03 1.032 1.04 1.06 1.07 1.08 1.2 1.24 1.37 1.48 1.69 1.74 1.77 1.90 1.94 2.5
    2.69 2.78 2.8 2.9 2.99 3.0 3.10 3.28 3.42 3.44 3.49 3.6 3.74 4.40 5.45 5.71 5.78 5.87 6.2 7.3
    7.305 7.59 10.3 10.51 10.84 11.4 11.5 12.1 12.76 13.12 13.2 13.5 15.0 18.5 30.30 30.74 33.07
    39.36 40.00 40.35 82.3 96.0 97.4 224.96 226.66
""".split()

NUMBER = re.compile(r"\d+\.\d+")

# Phrases of a lab notebook, not of a user's page: who did the work when, which ticket asked for it,
# the papers by their file names instead of their titles.
FORBIDDEN = {
    "a session": re.compile(r"\bsessions?\b", re.IGNORECASE),
    "an issue number": re.compile(r"\bissues?\s+#?\d", re.IGNORECASE),
    "a paper by its file name": re.compile(r"\bseeds?\s+0\d\d\b", re.IGNORECASE),
    "a paper as 'the seed'": re.compile(r"\b(the|in|as) seed('s)?\b(?!\s*\d)(?!\s*(%|=|of|and|for))", re.IGNORECASE),
    "a numbered stop of the work": re.compile(r"\bstop\s+\d+\b(?!\s*%)", re.IGNORECASE),
}


def _pages() -> list[Path]:
    """README.md and every Markdown page under docs/."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_the_fixture_holds_what_it_says() -> None:
    # An independent check of the capture: sorted, distinct, each one decimal number.
    assert len(OLD_README_FIGURES) == len(set(OLD_README_FIGURES)) == 260
    assert all(NUMBER.fullmatch(f) for f in OLD_README_FIGURES)
    assert OLD_README_FIGURES == sorted(OLD_README_FIGURES, key=lambda f: (float(f), f))


def test_every_figure_of_the_old_readme_is_still_in_the_docs() -> None:
    found: set[str] = set()
    for page in _pages():
        found.update(NUMBER.findall(page.read_text(encoding="utf-8")))
    missing = [f for f in OLD_README_FIGURES if f not in found]
    assert not missing, f"figures of the old README found in no page: {missing}"


def test_the_readme_is_a_short_page_with_the_two_commands() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) < 200
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"^(make \w+)", quick, re.MULTILINE)
    assert commands == ["make demo", "make test"]


@pytest.mark.parametrize("what", sorted(FORBIDDEN))
def test_no_page_speaks_of_how_the_work_was_organised(what: str) -> None:
    hits = [
        f"{page.relative_to(ROOT)}:{n}: {line.strip()}"
        for page in _pages()
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
        if FORBIDDEN[what].search(line)
    ]
    assert not hits, f"{what} on a user's page:\n" + "\n".join(hits)


DOC_REFERENCE = re.compile(r"\bdocs/[\w./-]+\.(?:md|png)")


def test_every_page_the_project_names_exists() -> None:
    # Code comments and pages point readers at docs/...; a page that moved must take its pointers along.
    files = [*_pages(), *sorted((ROOT / "src").rglob("*.py")), *sorted((ROOT / "tests").rglob("*.py"))]
    dangling = sorted(
        f"{path.relative_to(ROOT)}: {ref}"
        for path in files
        for ref in set(DOC_REFERENCE.findall(path.read_text(encoding="utf-8")))
        if not (ROOT / ref).exists()
    )
    assert not dangling, "pointers to pages that do not exist:\n" + "\n".join(dangling)
