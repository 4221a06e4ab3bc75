"""The repository explains itself: nothing shipped points at ../shared's notes (SPEC.md and
MAVLINK_NOTES.md are not shipped; only flight data there may be read), and every `docs/theory.md §N` /
`docs/autopilots.md §N` reference names a section that exists (issue 9, "What a newcomer sees")."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ["swarm_mav", "sitl_mock", "missions", "docs", "benchmarks", "README.md", "pyproject.toml"]
# ../shared/data may be read (flight logs for tests and calibration, which skip without it)
OUTSIDE = re.compile(r"SPEC\.md|SPEC §|SPEC section|MAVLINK_NOTES|\.\./shared(?!/data)|/work/")
REFERENCE = re.compile(r"docs/(theory|autopilots)\.md((?:\s*§\d+(?:\s*[-,]\s*§?\d+)*)?)")


def _files(with_tests: bool = False) -> list[Path]:
    out: list[Path] = []
    for name in SHIPPED + (["tests"] if with_tests else []):
        p = ROOT / name
        if p.is_file():
            out.append(p)
        elif p.is_dir():
            out += [f for f in p.rglob("*") if f.suffix in (".py", ".md", ".yaml", ".toml", ".json")
                    and "__pycache__" not in f.parts]
    return out


def _sections(doc: str) -> set[int]:
    text = (ROOT / "docs" / f"{doc}.md").read_text(encoding="utf-8")
    return {int(m) for m in re.findall(r"^## §(\d+) ", text, flags=re.M)}


def test_nothing_shipped_points_outside_the_repository() -> None:
    hits = [f"{f.relative_to(ROOT)}:{i}: {line.strip()}"
            for f in _files() for i, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1)
            if OUTSIDE.search(line)]
    assert not hits, "\n".join(hits)


@pytest.mark.parametrize("doc", ["theory", "autopilots"])
def test_every_section_reference_exists(doc: str) -> None:
    have = _sections(doc)
    assert len(have) >= 5, f"docs/{doc}.md has too few numbered sections: {sorted(have)}"
    missing = []
    for f in _files(with_tests=True):
        for m in REFERENCE.finditer(f.read_text(encoding="utf-8")):
            if m.group(1) != doc:
                continue
            for number in re.findall(r"\d+", m.group(2)):
                if int(number) not in have:
                    missing.append(f"{f.relative_to(ROOT)}: {m.group(0)}")
    assert not missing, "\n".join(missing)
