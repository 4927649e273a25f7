"""The documentation's links resolve: every relative Markdown link and image in README.md and
docs/*.md names a file or folder inside the repository, and no page names a path above the
repository root (a folder beside the clone does not exist on a fresh machine)."""

import pathlib
import re
import urllib.parse

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# A relative path in the text (in code spans too): one or more "../" then a name.
CLIMB = re.compile(r"(?<![\w.])((?:\.\./)+[\w.-]+)")

FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)  # fenced code blocks
CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)  # inline code spans
INLINE = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*(<[^>]*>|[^)\s]+)(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)", re.M)


def links(text: str) -> list[str]:
    """The targets of the inline links, images and reference definitions outside code."""
    text = CODE_SPAN.sub("", FENCE.sub("", text))
    return [m.group(1).strip("<>") for m in (*INLINE.finditer(text), *REFERENCE.finditer(text))]


def is_relative(target: str) -> bool:
    return not (target.startswith("#") or re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target))


def test_a_path_that_climbs_out_of_the_repository_is_found_and_one_that_stays_is_not():
    outside = [
        p
        for p in CLIMB.findall("see ../x/y and `../../z` or ../results/a.png")
        if ROOT not in (ROOT / "docs" / p).resolve().parents
    ]
    assert outside == ["../../z"]


def test_the_link_parser_skips_code_and_reads_images_titles_and_anchors():
    text = (
        '[a](docs/x.md) ![b](results/y.png "title") [c](http://e.org) [d](#top) [e](f.md#part)\n'
        "`[not](code.md)` ``[nor](span.md)``\n```\n[nor](fenced.md)\n```\n[ref]: g.md\n"
    )
    assert [t for t in links(text) if is_relative(t)] == ["docs/x.md", "results/y.png", "f.md#part", "g.md"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(page):
    broken = []
    for target in links(page.read_text()):
        if not is_relative(target):
            continue
        path = urllib.parse.unquote(target.split("#", 1)[0].split("?", 1)[0])
        if not path:
            continue
        resolved = (page.parent / path).resolve()
        inside = resolved == ROOT or ROOT in resolved.parents
        if path.startswith("/") or not inside or not resolved.exists():
            broken.append(f"{target} -> {resolved}" + ("" if inside else " (outside the repository)"))
    assert not broken, f"{page.relative_to(ROOT)}: links that do not resolve: {broken}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_page_names_a_path_above_the_repository_root(page):
    found = [
        (n, path)
        for n, line in enumerate(page.read_text().splitlines(), 1)
        for path in CLIMB.findall(line)
        if ROOT not in (page.parent / path).resolve().parents
    ]
    assert not found, f"{page.relative_to(ROOT)} names paths outside the repository: {found}"


def test_the_docs_pages_exist_and_the_index_links_them_all():
    docs = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert {
        "index.md",
        "design.md",
        "configuration.md",
        "reproducing.md",
        "reliability.md",
        "benchmarks.md",
        "results.md",
    } <= docs
    linked = {pathlib.Path(t.split("#")[0]).name for t in links((ROOT / "docs" / "index.md").read_text())}
    assert docs - {"index.md"} <= linked
