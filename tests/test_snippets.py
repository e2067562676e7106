"""Every ```python block of README.md and docs/**/*.md runs as written: each in a fresh
subprocess of the repository's venv Python, in an empty directory, with a timeout.

The blocks are found when the tests are collected, so a page added or rewritten is covered
without editing this file. Two marks, an HTML comment on the line before a block's opening
fence (blank lines between are allowed; MkDocs leaves the comment out of the page):

    <!-- snippet: skip REASON -->   the block is not run: a fragment (it uses names the page
                                    defines in prose) or it needs what a test machine has not
                                    (a lab's server, a GPU). REASON is required and says which.
    <!-- snippet: continue -->      the block runs after the page's previous block, in the same
                                    process: a page that builds one example over several blocks.
                                    Only the last block of such a chain is run (with the others
                                    before it); its test is named by its first block's line.

A block that defines ``test_*`` functions (a test for the reader's own suite) has them called
after it runs, as pytest would.

Budgets: before a block runs, :data:`SMALL` lowers its big numbers (training steps, env
counts, episodes) to small ones, so that a page may show the figures a reader would use and
the test still takes seconds. A replacement only ever lowers a number; the code is otherwise
run exactly as shown.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: The pages whose ```python blocks are run.
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: The repository's venv Python (the one ``scripts/venv.sh`` makes), else this one.
PYTHON = ROOT / ".venv" / "bin" / "python"
#: Seconds one block (or one chain of ``continue`` blocks) may take on a busy 2-core machine.
TIMEOUT_S = 300

#: ``(pattern, the largest value it may keep)``: the number in the pattern's group 1 is lowered
#: to that value where it is larger. Digits may carry underscores (``100_000``).
SMALL: list[tuple[str, int]] = [
    (r"\.learn\(\s*(?:total_timesteps\s*=\s*)?([\d_]+)", 512),  # SB3 training steps
    (r"\btotal_timesteps\s*=\s*([\d_]+)", 512),
    (r"\btimesteps\s*=\s*([\d_]+)", 512),
    (r"\bnum_envs\s*=\s*([\d_]+)", 8),
    # The vector env's pipelined groups (a divisor of the lowered num_envs); SB3's minibatch
    # is left as shown: one larger than the lowered rollout is that whole rollout.
    (r"(?:make_vec|VectorEnv)\([^()]*\bbatch_size\s*=\s*([\d_]+)", 4),
    (r"\bn_steps\s*=\s*([\d_]+)", 32),
    (r"\bepisodes\s*=\s*([\d_]+)", 10),  # the detector benchmark: one per site variant
    (r"\bseeds\s*=\s*range\(\s*([\d_]+)\s*\)", 8),
]

#: Appended to every run: calls the ``test_*`` functions a block defines, as pytest would.
CALL_TESTS = """

for _name, _test in list(globals().items()):
    if _name.startswith("test_") and callable(_test):
        _test()
"""

FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<lang>[\w+-]*)")
MARK = re.compile(r"^\s*<!--\s*snippet:\s*(?P<kind>[\w-]+)\s*(?P<arg>.*?)\s*-->\s*$")
KINDS = ("skip", "continue")


@dataclasses.dataclass
class Block:
    page: pathlib.Path
    line: int  # of the opening fence, 1-based
    code: str
    marks: dict[str, str]

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: pathlib.Path) -> list[Block]:
    """The ```python blocks of ``page``, dedented, with the marks just above each."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m["indent"], m["fence"], m["lang"].lower()
        end = i + 1
        close = re.compile(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$")
        while end < len(lines) and not close.match(lines[end]):
            end += 1
        if lang in ("python", "py"):
            body = [line[len(indent) :] if line.startswith(indent) else line.lstrip() for line in lines[i + 1 : end]]
            found.append(Block(page, i + 1, textwrap.dedent("\n".join(body)) + "\n", marks_above(lines, i)))
        i = end + 1
    return found


def marks_above(lines: list[str], fence: int) -> dict[str, str]:
    """The ``<!-- snippet: KIND ARG -->`` comments on the lines just above line ``fence``
    (0-based), skipping blank lines."""
    marks: dict[str, str] = {}
    j = fence - 1
    while j >= 0 and not lines[j].strip():
        j -= 1
    while j >= 0 and (m := MARK.match(lines[j])):
        marks[m["kind"]] = m["arg"]
        j -= 1
    return marks


def small(code: str) -> str:
    """``code`` with :data:`SMALL`'s numbers lowered."""
    for pattern, most in SMALL:

        def lower(m: re.Match, most=most) -> str:
            value = int(m[1].replace("_", ""))
            if value <= most:
                return m[0]
            start, end = m.span(1)
            return m[0][: start - m.start()] + str(most) + m[0][end - m.start() :]

        code = re.sub(pattern, lower, code)
    return code


def chains() -> list[pytest.param]:
    """One test per block, or per chain of ``continue`` blocks (run together); skipped blocks
    are skipped tests that say why."""
    params = []
    for page in PAGES:
        chain: list[Block] = []
        for block in blocks(page):
            if "continue" in block.marks and chain:
                chain.append(block)
                params[-1] = pytest.param(chain, id=chain[0].where)
                continue
            chain = [block]
            skip = block.marks.get("skip")
            params.append(pytest.param(chain, id=block.where, marks=pytest.mark.skip(reason=skip) if skip is not None else ()))
    return params


@pytest.mark.parametrize("chain", chains())
def test_snippet_runs(chain: list[Block], tmp_path):
    from osteodrill.core.server import find_server_binary

    code = "\n".join(small(b.code) for b in chain)
    (tmp_path / "snippet.py").write_text(code + CALL_TESTS)
    python = PYTHON if PYTHON.exists() else pathlib.Path(sys.executable)
    env = {**os.environ, "OSTEODRILL_SERVER": str(find_server_binary()), "MPLBACKEND": "Agg"}
    try:
        r = subprocess.run(
            [str(python), "snippet.py"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{chain[0].where}: still running after {TIMEOUT_S} s; ran:\n{code}")
    assert r.returncode == 0, f"{chain[0].where} failed (exit {r.returncode}); ran:\n{code}\n--- stderr:\n{r.stderr[-3000:]}"


def test_every_mark_is_known_and_sits_on_a_python_block():
    """A misspelt mark, a skip without its reason, a ``continue`` with nothing before it, or a
    mark that no block follows would silently run or skip the wrong thing."""
    problems = []
    for page in PAGES:
        lines = page.read_text(encoding="utf-8").splitlines()
        marked = {b.line for b in blocks(page) if b.marks}
        first = {b.line for b in blocks(page)[:1]}
        for block in blocks(page):
            for kind, arg in block.marks.items():
                if kind not in KINDS:
                    problems.append(f"{block.where}: unknown mark {kind!r} (known: {', '.join(KINDS)})")
                if kind == "skip" and not arg:
                    problems.append(f"{block.where}: skip without a reason")
                if kind == "continue" and block.line in first:
                    problems.append(f"{block.where}: continue on the page's first block")
        for n, line in enumerate(lines):
            if MARK.match(line) or "<!-- snippet" in line:
                j = n + 1
                while j < len(lines) and (not lines[j].strip() or MARK.match(lines[j])):
                    j += 1
                if j + 1 not in marked:
                    problems.append(f"{page.relative_to(ROOT)}:{n + 1}: a snippet mark not right above a ```python block")
    assert not problems, "\n".join(problems)


def test_the_readme_has_a_block_to_run_and_budgets_only_lower_numbers():
    # Discovery that found nothing would pass every page.
    assert blocks(ROOT / "README.md"), "no ```python block found in README.md"
    assert small("model.learn(100_000, progress_bar=True)") == "model.learn(512, progress_bar=True)"
    assert small("make_vec('x', num_envs=1024, batch_size=512)") == "make_vec('x', num_envs=8, batch_size=4)"
    assert small("PPO('MlpPolicy', env, n_steps=256, batch_size=4096)") == "PPO('MlpPolicy', env, n_steps=32, batch_size=4096)"
    assert small("OsteodrillVecEnv('FeedControl', num_envs=4)") == "OsteodrillVecEnv('FeedControl', num_envs=4)"
    assert small("evaluate(p, seeds=range(1000))") == "evaluate(p, seeds=range(8))"
