"""What the code cites is in the clone: every ``docs/<page>.md#<heading>`` named in the package, the
tools, the experiments, the tests and the configs exists, and none sends a reader to the external
spec the project started from (its section numbers live on as headings of docs/reference.md)."""

from __future__ import annotations

import re
from pathlib import Path

from test_docs_commands import _anchors

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("rvop_dist", "tools", "experiments", "tests", "configs", "cluster")
SOURCES = sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*") if p.suffix in (".py", ".yaml"))
CITATION = re.compile(r"docs/[\w/.-]*?\.md(?:#[\w-]+)?")
# "spec" followed by a section sign, or the external folder (spelt so that this file does not match)
EXTERNAL = re.compile("spec \N{SECTION SIGN}|shared/" + "spec", re.IGNORECASE)


def test_there_are_sources_and_citations():
    assert len(SOURCES) > 100
    assert sum(len(CITATION.findall(p.read_text())) for p in SOURCES) > 50


def test_cited_pages_and_headings_exist():
    missing = []
    for source in SOURCES:
        for citation in CITATION.findall(source.read_text()):
            page, _, anchor = citation.partition("#")
            target = ROOT / page
            if not target.is_file() or (anchor and anchor not in _anchors(target)):
                missing.append(f"{source.relative_to(ROOT)}: {citation}")
    assert not missing, "cited, but no such page or heading:\n" + "\n".join(missing)


def test_nothing_cites_the_external_spec():
    found = [
        f"{source.relative_to(ROOT)}:{n}: {line.strip()}"
        for source in SOURCES
        for n, line in enumerate(source.read_text().splitlines(), 1)
        if EXTERNAL.search(line)
    ]
    assert not found, "cite docs/reference.md#<heading> instead:\n" + "\n".join(found)
