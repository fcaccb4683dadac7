"""The docs a newcomer walks (README.md and docs/*.md) hold together.

Every relative link resolves: to a file of the repository and, with ``#anchor``, to a heading
of that page (GitHub's anchors). Every ``qfsitl …`` command line shown in a code block parses
with the real command-line parser (``qfsitl.cli.build_parser``; nothing runs), and the repo
files it names exist; every ``scripts/…`` and ``python bench/…`` line names a file that
exists. In process, no subprocess: the fast tier.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import re
import shlex
from functools import cache
from pathlib import Path

import pytest

from qfsitl.cli import COMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
INLINE_CODE = re.compile(r"`+[^`]*`+")
SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)
#: ``<out>``-style placeholders in a shown command, replaced by a word before parsing
PLACEHOLDER = re.compile(r"<[A-Za-z][\w .-]*>")
#: an argument that names a file of the repository
REPO_PATH = re.compile(r"^(missions|docs|bench|scripts|tests|docker|sim_vehicle|qfsitl)/")
#: shell words that end one command and start another
#: an inline code span that shows a qfsitl command, and an option named in it
INLINE_QFSITL = re.compile(r"`(qfsitl [^`]+)`")
OPTION = re.compile(r"(?<![\w-])--[a-z][\w-]*")
#: the languages of a fenced block whose lines are shell commands
SHELL_FENCES = {"", "sh", "bash", "shell", "console"}
SHELL_OPERATORS = {"&&", "||", ";", "|", "&", ";;"}


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of ``text`` outside fenced code blocks."""
    out, fenced = [], False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append((number, line))
    return out


def code_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of the shell code shown in ``text``: fenced blocks marked ``sh``,
    ``bash``, ``shell``, ``console`` or nothing (not ``text``, ``python``, ``yaml`` …: output
    and other languages), only the ``$ `` lines of a block that has such prompts, and
    indented lines (4 spaces or a tab) that start a ``qfsitl`` command; ``\\``
    continuations joined."""
    out: list[tuple[int, str]] = []
    lines = text.splitlines()
    fence: str | None = None  # the open block's language, None outside a block
    prompts = False
    pending, start = "", 0
    for number, line in enumerate(lines, 1):
        match = FENCE.match(line)
        if match:
            if fence is None:
                fence = line.strip()[3:].strip().split(" ")[0].lower()
                block = itertools.takewhile(lambda b: not FENCE.match(b), lines[number:])
                prompts = any(b.lstrip().startswith("$ ") for b in block)
            else:
                fence = None
            continue
        shell = fence in SHELL_FENCES and (not prompts or line.lstrip().startswith("$ "))
        indented = fence is None and line.startswith(("    ", "\t")) and \
            line.strip().startswith("qfsitl ")
        if not (shell or indented or pending):
            continue
        if not pending:
            start = number
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = ""
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, markup and punctuation dropped, spaces to
    hyphens (a duplicate gets ``-1``, ``-2``, …: see ``anchors``)."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).replace("`", "").lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every heading anchor of a Markdown page, duplicates numbered as GitHub numbers them."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(text):
        match = HEADING.match(line)
        if not match:
            continue
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        out.add(base if count == 0 else f"{base}-{count}")
    return out


def link_problems(path: Path, text: str, root: Path) -> list[str]:
    """Each relative link of ``text`` (the page at ``path``) that names no file under
    ``root``, or an anchor that no heading of its page has: one line each."""
    problems = []
    for number, line in prose_lines(text):
        for target in LINK.findall(INLINE_CODE.sub("", line)):
            if SCHEME.match(target):
                continue  # http:, https:, mailto: … are not ours to check
            file_part, _, anchor = target.partition("#")
            page = (path.parent / file_part).resolve() if file_part else path.resolve()
            where = f"{path.name}:{number}: {target}"
            if not page.is_relative_to(root.resolve()):
                problems.append(f"{where}: outside the repository")
            elif not page.exists():
                problems.append(f"{where}: no such file")
            elif anchor and page.suffix == ".md" and anchor not in anchors(page.read_text()):
                problems.append(f"{where}: no heading #{anchor} in {page.name}")
    return problems


def shell_commands(line: str) -> list[list[str]]:
    """The commands of a shown shell line: words, ``#`` comments and a leading ``$`` prompt
    dropped, split at ``&&``, ``;``, ``|``, ``&``; ``[]`` when it is no shell (Python …)."""
    lexer = shlex.shlex(PLACEHOLDER.sub("x", line), posix=True, punctuation_chars=";&|")
    lexer.whitespace_split = True
    try:
        words = list(lexer)
    except ValueError:
        return []
    commands, current = [], []
    for word in words:
        if word in SHELL_OPERATORS:
            commands.append(current)
            current = []
        else:
            current.append(word)
    commands.append(current)
    return [c[1:] if c[:1] == ["$"] else c for c in commands if c]


@cache
def parser_for(command: str) -> argparse.ArgumentParser:
    """The real parser, with only ``command``'s module imported."""
    return build_parser((command,))


def parse_problem(argv: list[str]) -> str | None:
    """Why ``qfsitl`` with ``argv`` would not parse (argparse's own message), or None."""
    if not argv or argv[0].startswith("-"):
        argv_ok = argv in ([], ["--help"], ["-h"])
        return None if argv_ok else f"no subcommand in {argv}"
    if argv[0] not in COMMANDS:
        return f"{argv[0]!r} is not a qfsitl command"
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser_for(argv[0]).parse_args(argv)
    except SystemExit as exit_:
        if exit_.code not in (0, None):
            return err.getvalue().strip().splitlines()[-1]
    return None


def command_problems(path: Path, text: str, root: Path) -> list[str]:
    """Each ``qfsitl …`` line of the code in ``text`` that does not parse or names a repo
    file that is missing, and each ``scripts/…`` / ``python bench/…`` naming no file."""
    problems = []
    for number, line in code_lines(text):
        for words in shell_commands(line):
            where = f"{path.name}:{number}: {' '.join(words)}"
            program = Path(words[0]).name
            if words[0] == "qfsitl" or words[0].endswith("/qfsitl"):
                problem = parse_problem(words[1:])
                if problem:
                    problems.append(f"{where}: {problem}")
                files = [w for w in words[1:] if REPO_PATH.match(w.split("=")[-1])]
            elif program.startswith("python") and len(words) > 1 and \
                    words[1].endswith(".py"):
                files = [words[1]]
            elif words[0].startswith("scripts/"):
                files = [words[0]] + [w for w in words[1:] if REPO_PATH.match(w)]
            else:
                continue
            problems += [f"{where}: no such file {f}" for f in files
                         if not (root / f.split("=")[-1]).exists()]
    return problems


def options_of(command: str) -> set[str]:
    """Every option string of ``qfsitl command`` (its own and the shared ones)."""
    top = parser_for(command)
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices[command]._option_string_actions)


def inline_problems(path: Path, text: str) -> list[str]:
    """Each ``qfsitl …`` span of inline code in the prose of ``text`` (a synopsis such as
    ``qfsitl run --mission FILE [--out DIR]`` or a fragment such as ``qfsitl record --nice N``)
    whose subcommand does not exist or that names an option its subcommand does not have."""
    problems = []
    for number, line in prose_lines(text):
        for span in INLINE_QFSITL.findall(line):
            words = span.split()
            where = f"{path.name}:{number}: `{span}`"
            if words[1] in ("--help", "-h", "…", "..."):
                continue
            if words[1] not in COMMANDS:
                problems.append(f"{where}: {words[1]!r} is not a qfsitl command")
                continue
            known = options_of(words[1])
            problems += [f"{where}: qfsitl {words[1]} has no option {option}"
                         for option in OPTION.findall(span) if option not in known]
    return problems


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page: Path) -> None:
    assert link_problems(page, page.read_text(), ROOT) == []


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_command_shown_parses(page: Path) -> None:
    assert command_problems(page, page.read_text(), ROOT) == []


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_option_named_in_the_prose_exists(page: Path) -> None:
    assert inline_problems(page, page.read_text()) == []


def test_the_pages_of_the_manual_are_there_and_the_readme_is_a_front_door() -> None:
    """The topics of issue 21 item 5 each have their page, linked from the README, which
    stays at most ~300 lines and keeps the two commands that CI runs."""
    readme = (ROOT / "README.md").read_text()
    for topic in ("ground-stations", "flight-stacks", "missions", "telemetry", "campaigns",
                  "reliability", "benchmarks", "architecture", "testing", "design", "cli"):
        assert (ROOT / "docs" / f"{topic}.md").exists(), topic
        assert f"](docs/{topic}.md" in readme, f"README does not link docs/{topic}.md"
    assert len(readme.splitlines()) <= 300
    assert "scripts/demo " in readme and "scripts/test " in readme
    assert "exec scripts/test" in (ROOT / ".ci" / "run").read_text()


def test_every_page_is_reachable_from_the_readme() -> None:
    readme = (ROOT / "README.md").read_text()
    linked = {Path(t.partition("#")[0]).name for _, line in prose_lines(readme)
              for t in LINK.findall(line)}
    assert {p.name for p in DOCS[1:]} <= linked


# -- the checks themselves fail on what they are meant to find --------------------------

SNIPPET = """# A page

## Some section

See [the section](#some-section), [another page](other.md#its-heading) and
[the readme](../README.md). `[not a link](nowhere.md)` is code; so is
`qfsitl record --out FILE.mcap [--nice N] [--defer-above MB_S]`, a synopsis.

```sh
qfsitl simulate --mission missions/steps.yaml --out <out>   # a comment
.venv/bin/qfsitl run --mission missions/steps.yaml --realtime --speed 2 &
python bench/codec.py --smoke
scripts/test --fast
```

    qfsitl vehicle --lockstep

```text
qfsitl vehicle 0 (system 1): offboard link up, ground station up, real time
```

```
$ qfsitl campaign --mission missions/steps.yaml --vary 'wind.velocity_m_s[0]=normal(0,1)'
error: what the command printed, not a command
```
"""


def _snippet(tmp_path: Path, extra: str = "") -> tuple[Path, str, Path]:
    (tmp_path / "README.md").write_text("# R\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other\n\n## Its heading\n")
    page = tmp_path / "docs" / "page.md"
    page.write_text(SNIPPET + extra)
    return page, page.read_text(), tmp_path


def test_a_good_snippet_has_no_problems(tmp_path: Path) -> None:
    page, text, root = _snippet(tmp_path)
    assert link_problems(page, text, root) == []
    assert command_problems(page, text, ROOT) == []
    assert inline_problems(page, text) == []


@pytest.mark.parametrize("link, expected", [
    ("[gone](gone.md)", "no such file"),
    ("[gone](#no-such-section)", "no heading #no-such-section in page.md"),
    ("[gone](other.md#its-headin)", "no heading #its-headin in other.md"),
    ("![gone](missing.png)", "no such file"),
    ("[out](../../elsewhere.md)", "outside the repository"),
])
def test_a_broken_link_is_found(tmp_path: Path, link: str, expected: str) -> None:
    page, text, root = _snippet(tmp_path, f"\nAnd {link}.\n")
    problems = link_problems(page, text, root)
    assert len(problems) == 1 and expected in problems[0], problems


@pytest.mark.parametrize("line, expected", [
    ("qfsitl run --mission missions/steps.yaml --no-such-option", "unrecognized arguments"),
    ("qfsitl simulate --seed many --mission missions/steps.yaml", "invalid int value"),
    ("qfsitl offboard", "required"),
    ("qfsitl fly --mission missions/steps.yaml", "'fly' is not a qfsitl command"),
    ("qfsitl simulate --mission missions/nope.yaml", "no such file missions/nope.yaml"),
    ("python bench/nope.py --smoke", "no such file bench/nope.py"),
    ("scripts/nope --fast", "no such file scripts/nope"),
    ("$ qfsitl vehicle && qfsitl monitor --bogus", "unrecognized arguments: --bogus"),
    ("qfsitl campaign --mission missions/steps.yaml \\\n    --runs lots", "--runs: invalid"),
])
def test_a_wrong_command_is_found(tmp_path: Path, line: str, expected: str) -> None:
    page, text, _ = _snippet(tmp_path, f"\n```sh\n{line}\n```\n")
    problems = command_problems(page, text, ROOT)
    assert len(problems) == 1 and expected in problems[0], problems


@pytest.mark.parametrize("span, expected", [
    ("`qfsitl record --out FILE.mcap [--nice N] [--defer-abov MB_S]`",
     "qfsitl record has no option --defer-abov"),
    ("`qfsitl flyaway --mission FILE`", "'flyaway' is not a qfsitl command"),
])
def test_a_wrong_option_in_the_prose_is_found(tmp_path: Path, span: str, expected: str) -> None:
    page, text, _ = _snippet(tmp_path, f"\nThe option {span} does it.\n")
    problems = inline_problems(page, text)
    assert len(problems) == 1 and expected in problems[0], problems


def test_github_anchors() -> None:
    text = ("# The bridge: `qfsitl vehicle --bridge px4|ardupilot`\n## Waypoint plans: "
            "AUTO.MISSION, geofence\n## The vehicle ↔ offboard protocol\n## Frames\n"
            "## Frames\n```\n# not a heading\n```\n")
    assert anchors(text) == {"the-bridge-qfsitl-vehicle---bridge-px4ardupilot",
                             "waypoint-plans-automission-geofence",
                             "the-vehicle--offboard-protocol", "frames", "frames-1"}
