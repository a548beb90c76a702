"""Links in the repository's Markdown outside docs/ (README.md, CHANGELOG.md, results/ and
benchmarks/ READMEs and records): every relative link names a file or folder that exists, and a
``#anchor`` into a Markdown file names one of its headings, as GitHub renders them. (The pages
under docs/ are checked by ``mkdocs build --strict``.)"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
CODE = re.compile(r"`[^`\n]*`")


def markdown_files() -> list[Path]:
    """Tracked and untracked (not ignored) Markdown files outside docs/; outside a git checkout,
    those of the project's own folders."""
    try:
        out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "*.md"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        out = [str(p.relative_to(ROOT)) for top in ("benchmarks", "results", "examples", "src")
               for p in (ROOT / top).rglob("*.md")] + [p.name for p in ROOT.glob("*.md")]
    return sorted(ROOT / f for f in out if not f.startswith("docs/") and (ROOT / f).is_file())


def github_anchors(text: str) -> set[str]:
    """The anchors GitHub gives a Markdown file's headings: lower case, punctuation dropped,
    spaces to hyphens, a repeated one suffixed -1, -2, ..."""
    seen: dict[str, int] = {}
    anchors = set()
    for line in FENCE.sub("", text).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def links(path: Path) -> list[str]:
    text = CODE.sub("", FENCE.sub("", path.read_text(encoding="utf-8")))
    return [a or b for a, b in LINK.findall(text)]


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    """``target (why)`` for each relative link of ``path`` that names no file, or no heading."""
    broken = []
    for target in links(path):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            broken.append(f"{target} (no {dest.relative_to(root) if dest.is_relative_to(root) else dest})")
        elif anchor and dest.suffix == ".md" and anchor not in github_anchors(dest.read_text(encoding="utf-8")):
            broken.append(f"{target} (no heading #{anchor} in {dest.relative_to(root)})")
    return broken


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path) -> None:
    assert broken_links(path) == [], f"broken links in {path.relative_to(ROOT)}"


def test_the_check_finds_a_broken_file_link_and_a_broken_anchor(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "README.md").write_text("# Benchmarks\n", encoding="utf-8")
    page = tmp_path / "sub" / "page.md"
    page.write_text("# Probe\n\n[ok](README.md#benchmarks) [self](#probe) [gone](nothere.md) "
                    "[anchor](README.md#no-such-heading) `[code](ignored.md)` [web](https://example.org/x.md)\n",
                    encoding="utf-8")
    assert broken_links(page, root=tmp_path) == [
        "nothere.md (no sub/nothere.md)", "README.md#no-such-heading (no heading #no-such-heading in sub/README.md)"]


def test_github_anchors_follow_githubs_rules() -> None:
    text = "# The run folder\n## `mdcsan bench`: speed\n## Pop-DAN's output units\n# The run folder\n"
    assert github_anchors(text) == {"the-run-folder", "mdcsan-bench-speed", "pop-dans-output-units",
                                    "the-run-folder-1"}
