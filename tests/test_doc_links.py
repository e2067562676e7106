"""Every ``docs/`` page the repository cites exists, and every ``#anchor`` on one is a heading.

``docs/`` was reorganised (tutorials/, how-to/, reference/, explanation/, results/) and code
comments, scripts and the changelog kept citing the old paths. This reads the tracked and
untracked files (git's list, ``.gitignore`` applied; build output and venvs left out), so a
page that moves or a heading that is renamed fails here, not in a reader's browser. No server.
"""

from __future__ import annotations

import re
import subprocess
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# A cited path: "docs/" at the start of a word (not "python-client/docs/..." or "../docs/"),
# then the path to a .md file, then an optional "#anchor".
CITE = re.compile(r"(?<![\w./-])(docs/[\w./-]*?\.md)(?:#([\w-]+))?(?![\w/])")

# Not sources: build output, virtual environments, binary files.
SKIP_DIRS = {"out", "target", ".git", "node_modules", "__pycache__"}
SKIP_SUFFIXES = {".png", ".jpg", ".jpeg", ".gif", ".pt", ".zip", ".gz", ".whl", ".so", ".npz", ".pkl", ".bin"}


def repo_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout.decode()
        names = [n for n in out.split("\0") if n]
    except (OSError, subprocess.CalledProcessError):
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()]
    files = []
    for name in names:
        parts = Path(name).parts
        if any(part in SKIP_DIRS or part.startswith(".venv") for part in parts):
            continue
        if Path(name).suffix.lower() in SKIP_SUFFIXES:
            continue
        path = ROOT / name
        if path.is_file():
            files.append(path)
    return files


def slugify(text: str) -> str:
    """Python-Markdown's ``toc`` slug (mkdocs' default): what ``#anchor`` a heading gets."""
    text = re.sub(r"<[^>]+>", "", text)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link's text, not its target
    text = text.replace("`", "")
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(page: Path) -> set[str]:
    """The heading anchors of a Markdown page (an explicit ``{#id}`` wins), fenced code left out."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
            continue
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if fenced or not m:
            continue
        title = m.group(1)
        explicit = re.search(r"\{[^}]*#([\w-]+)[^}]*\}\s*$", title)
        if explicit:
            found.add(explicit.group(1))
            continue
        slug = slugify(title)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        found.add(slug if n == 0 else f"{slug}_{n}")
    for m in re.finditer(r"""\bid=["']([\w-]+)["']|\{:?\s*#([\w-]+)""", page.read_text(encoding="utf-8")):
        found.add(m.group(1) or m.group(2))
    return found


def cited_paths() -> list[tuple[str, int, str, str | None]]:
    cites = []
    for path in repo_files():
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        if "docs/" not in text:
            continue
        rel = str(path.relative_to(ROOT))
        for lineno, line in enumerate(text.splitlines(), 1):
            for m in CITE.finditer(line):
                cites.append((rel, lineno, m.group(1), m.group(2)))
    return cites


def test_the_scan_sees_the_citations():
    """The scan finds the paths the repository is known to cite (else the next test proves nothing)."""
    cites = {(f, p) for f, _, p, _ in cited_paths()}
    assert ("README.md", "docs/tutorials/first-hour.md") in cites
    assert any(f.endswith(".py") and f.startswith("python-client/") for f, _ in cites)
    assert any(f.endswith(".rs") for f, _ in cites)


def test_the_regex_reads_a_citation_as_a_reader_would():
    d = "docs" + "/"  # spelt apart so that this file cites no page itself
    line = f"see {d}how-to/install.md, ({d}model.md#the-drill) and python-client/{d}x.md `{d}a_b.md`."
    got = [(m.group(1), m.group(2)) for m in CITE.finditer(line)]
    assert got == [(d + "how-to/install.md", None), (d + "model.md", "the-drill"), (d + "a_b.md", None)]


def test_slugs_match_mkdocs():
    assert slugify("The stop head's rules") == "the-stop-heads-rules"
    assert slugify("Results: FeedControl-v3") == "results-feedcontrol-v3"
    assert slugify("`train` and `evaluate`") == "train-and-evaluate"


def test_every_cited_docs_page_exists():
    missing = [f"{f}:{n}: {p}" for f, n, p, _ in cited_paths() if not (ROOT / p).is_file()]
    assert not missing, (
        "cited docs pages that do not exist (docs/ is tutorials/, how-to/, reference/, explanation/, results/):\n" + "\n".join(missing)
    )


def test_every_cited_anchor_is_a_heading():
    cache: dict[str, set[str]] = {}
    bad = []
    for f, n, p, anchor in cited_paths():
        if anchor is None or not (ROOT / p).is_file():
            continue
        if p not in cache:
            cache[p] = anchors(ROOT / p)
        if anchor not in cache[p]:
            bad.append(f"{f}:{n}: {p}#{anchor}")
    assert not bad, "cited anchors that are no heading of their page:\n" + "\n".join(bad)


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__, "-q"]))
