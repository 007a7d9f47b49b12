"""The documents hold together: every relative link resolves, and every command line they show is one the CLI
accepts.

No JAX: the links are read as text, and the commands are parsed by click (through Typer) without running, so
the file runs in a few seconds.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
DOCUMENTS = sorted([ROOT / "README.md", ROOT / "RESULTS.md", ROOT / "BENCHMARKS.md", *(ROOT / "docs").glob("*.md")])
COMMAND_DOCUMENTS = [ROOT / "README.md", ROOT / "docs" / "cli.md"]

FENCE = re.compile(r"^```.*?^```", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def prose(text: str) -> str:
    """The text without fenced code blocks or inline code, where brackets are not links."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lowercase, punctuation but '-' and '_' dropped, each space a '-'."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file's headings, with GitHub's -1, -2 ... for repeated ones."""
    seen: dict[str, int] = {}
    found = set()
    for line in FENCE.sub("", path.read_text()).splitlines():
        match = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not match:
            continue
        base = slug(match.group(1))
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def links(path: Path) -> list[str]:
    return [target for target in LINK.findall(prose(path.read_text()))
            if not re.match(r"^[a-z][a-z0-9+.-]*:", target)]  # http:, https:, mailto: are not checked


def broken_links(path: Path) -> list[str]:
    broken = []
    for target in links(path):
        file_part, _, anchor = target.partition("#")
        linked = (path.parent / file_part).resolve() if file_part else path
        if not linked.exists():
            broken.append(f"{target} (no file {linked.relative_to(ROOT) if linked.is_relative_to(ROOT) else linked})")
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
            broken.append(f"{target} (no heading #{anchor} in {linked.name})")
    return broken


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    assert broken_links(path) == []


def test_the_slug_follows_github():
    assert slug("6. Fidelity anchor (`--preset paper`)") == "6-fidelity-anchor---preset-paper"
    assert slug("Sawyer box, bin and peg (paper: first success after 3,197 / 9,329 / 15,895 episodes)") == (
        "sawyer-box-bin-and-peg-paper-first-success-after-3197--9329--15895-episodes")
    assert slug("The 2×2 grid at the default's full 8M env steps") == "the-22-grid-at-the-defaults-full-8m-env-steps"


def test_a_broken_link_is_found(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# Top\n\n[here](#top) [there](#nowhere) [gone](missing.md) `[not](a-link.md)`\n")
    assert broken_links(page) == ["#nowhere (no heading #nowhere in page.md)",
                                  f"missing.md (no file {(tmp_path / 'missing.md').resolve()})"]


def command_lines(path: Path) -> list[str]:
    """The ``sgcrl-mini ...`` lines of a document's fenced code blocks, trailing comments stripped."""
    lines = []
    for block in FENCE.findall(path.read_text()):
        for line in block.splitlines()[1:-1]:
            line = re.sub(r"\s+#\s.*$", "", line).strip()
            if line.startswith("sgcrl-mini"):
                lines.append(line)
    return lines


def parse(line: str) -> None:
    """Let click resolve the subcommand and parse and validate its options, without running it.

    ``...`` (more directories of the same kind) is dropped. ``--help`` and ``--version`` stop the parse at once
    with exit code 0, as they do on the command line; that counts as accepted.
    """
    import typer.main

    import cli

    args = [arg for arg in shlex.split(line)[1:] if arg != "..."]
    group = typer.main.get_command(cli.app)
    try:
        with group.make_context("sgcrl-mini", list(args)) as context:
            # click keeps the subcommand's name apart (``_protected_args`` since 8.2, ``protected_args`` before)
            protected = getattr(context, "_protected_args", None)
            if protected is None:
                protected = context.protected_args
            name, command, rest = group.resolve_command(context, [*protected, *context.args])
            with command.make_context(name, list(rest), parent=context):
                pass
    except Exception as error:
        if getattr(error, "exit_code", None) != 0:
            raise


COMMANDS = [(path.relative_to(ROOT), line) for path in COMMAND_DOCUMENTS for line in command_lines(path)]


def test_the_documents_show_commands():
    assert len([c for c in COMMANDS if str(c[0]) == "README.md"]) >= 5
    assert len([c for c in COMMANDS if str(c[0]) == "docs/cli.md"]) >= 10


@pytest.mark.parametrize("where, line", COMMANDS, ids=[f"{p}: {line}" for p, line in COMMANDS])
def test_every_command_line_is_accepted_by_the_cli(where, line):
    parse(line)


@pytest.mark.parametrize("line", ["sgcrl-mini train spiral --no-such-flag", "sgcrl-mini train spiral --seed x",
                                  "sgcrl-mini trian spiral", "sgcrl-mini eval"])
def test_a_wrong_command_line_is_refused(line):
    with pytest.raises(Exception) as error:
        parse(line)
    assert getattr(error.value, "exit_code", None) == 2


def test_the_readme_stays_a_five_minute_read():
    # Reference material belongs in docs/, results in RESULTS.md and BENCHMARKS.md.
    assert len((ROOT / "README.md").read_bytes()) < 15_000
