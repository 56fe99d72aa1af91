"""MkDocs hooks of the documentation site: pages that are built from the repository's own files.

- ``<!-- cards: PREFIX -->`` on a line of its own becomes every dataset card in
  ``datasets/cards/`` whose file name starts with PREFIX (the cards are written
  by ``datasets/make_cards.py``, so the site never holds a second copy);
- ``<!-- docstring: PATH -->`` becomes the module docstring of the Python file
  PATH (an environment's docstring is its page, as in PettingZoo), read without
  importing it, so optional extras such as SMAX need not be installed;
- ``<!-- cli-reference -->`` becomes the reference of every ``ma-offline``
  command, rendered from the Typer app (its commands' help, arguments and
  options, as ``ma-offline COMMAND --help`` prints them).

Included text has its headings moved below the last heading that precedes the
comment. Links from a page to repository files outside ``docs/`` (results
tables, learners/CONTRACT.md, figures) keep working on GitHub and on the site:
each linked file is served under ``repo/<its path>``, and so is everything the
linked Markdown files link to in turn; their links back into ``docs/`` lead to
the site's pages.
"""

from __future__ import annotations

import ast
import inspect
import posixpath
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
CARDS = REPO / "datasets" / "cards"
MOUNT = "repo"  # repository files that pages link to are served under repo/<path>

DIRECTIVE = re.compile(r"^<!-- (cards|docstring|cli-reference)(?:: (\S+))? -->$", re.M)
HEADING = re.compile(r"^(#{1,6}) ", re.M)
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)(\))")


# ---- includes ----------------------------------------------------------------------------------------------------------


def card_files(prefix: str) -> list[Path]:
    """The cards of one family (``cliffnav``, ``mamujoco--hopper-3x1``, ``smax``), in name order."""
    cards = sorted(CARDS.glob(f"{prefix}*.md"))
    if not cards:
        raise ValueError(f"no dataset card in {CARDS} starts with {prefix!r}")
    return cards


def module_docstring(path: str) -> str:
    source = REPO / path
    docstring = ast.get_docstring(ast.parse(source.read_text()), clean=True)
    if not docstring:
        raise ValueError(f"{path} has no module docstring to include")
    return docstring


def demote(markdown: str, levels: int) -> str:
    """Every heading `levels` deeper (at most h6), outside code blocks."""

    def shift(text: str) -> str:
        return HEADING.sub(lambda m: "#" * min(6, len(m.group(1)) + levels) + " ", text)

    pieces, last = [], 0
    for fence in FENCE.finditer(markdown):
        pieces += [shift(markdown[last : fence.start()]), fence.group(0)]
        last = fence.end()
    return "".join([*pieces, shift(markdown[last:])])


def cli_reference() -> str:
    """One section per ``ma-offline`` command, command group (``ma-offline`` itself, ``bench``) and subcommand: what it
    does, its usage line and a table of its arguments and options."""
    import typer

    from ma_offline_envs.cli import app

    def section(command, context) -> str:  # click objects (Typer vendors its own click)
        usage = " ".join([context.command_path, *command.collect_usage_pieces(context)])
        params = [param for param in command.get_params(context) if param.name != "help"]
        rows = [record for param in params if (record := param.get_help_record(context))]
        parts = [f"## `{context.command_path}`", cell_text(command.help or ""), f"```\n{usage}\n```"]
        if rows:
            table = ["| argument or option | meaning |", "|---|---|"]
            parts.append("\n".join(table + [f"| `{cell(names)}` | {prose(cell(meaning))} |" for names, meaning in rows]))
        return "\n\n".join(parts)

    def sections(command, context) -> list[str]:
        found = [section(command, context)]
        for name in command.list_commands(context) if hasattr(command, "list_commands") else ():  # a group: its commands
            sub = command.get_command(context, name)
            if sub is not None and not sub.hidden:
                found += sections(sub, sub.context_class(sub, info_name=name, parent=context))
        return found

    group = typer.main.get_command(app)
    return "\n\n".join(sections(group, group.context_class(group, info_name="ma-offline")))


def cell_text(text: str) -> str:
    """A command's help as Markdown: click's no-rewrap marker dropped."""
    return prose(inspect.cleandoc(text).replace("\b\n", ""))


def prose(text: str) -> str:
    """Help text as Markdown that reads as the terminal shows it: angle brackets and asterisks kept as text."""
    pieces = re.split(r"(`[^`]*`)", text)  # code spans stay as they are
    return "".join(p if p.startswith("`") else p.replace("<", "&lt;").replace("*", "\\*") for p in pieces)


def cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def expand(markdown: str) -> str:
    """The page with its include comments replaced by what they name."""

    def include(match: re.Match) -> str:
        kind, argument = match.group(1), match.group(2)
        headings = HEADING.findall(FENCE.sub("", markdown[: match.start()]))
        level = len(headings[-1]) if headings else 0  # the included text goes below the last heading before it
        if kind == "cards":
            text = "\n\n".join(path.read_text().strip() for path in card_files(argument))
        elif kind == "docstring":
            text = module_docstring(argument)
        else:
            return demote(cli_reference(), max(level - 1, 0))  # its sections are h2
        return demote(text, level)

    return DIRECTIVE.sub(include, markdown)


# ---- links to repository files -------------------------------------------------------------------------------------------


def repo_links(markdown: str, source: Path) -> list[tuple[str, Path, str]]:
    """(link as written, the repository file it names, its #anchor) for every relative link outside code blocks."""
    found = []
    for match in LINK.finditer(FENCE.sub("", markdown)):
        target = match.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
            continue
        path, _, anchor = target.partition("#")
        real = (source.parent / path).resolve()
        if real.is_dir() and (real / "README.md").is_file():
            real = real / "README.md"
        found.append((target, real, anchor))
    return found


def outside_docs(path: Path) -> bool:
    return path.is_relative_to(REPO) and not path.is_relative_to(DOCS)


def mounted_uri(path: Path) -> str:
    return f"{MOUNT}/{path.relative_to(REPO).as_posix()}"


def on_files(files, config):
    """Serve every repository file that a page links to (and what linked Markdown files link to) under repo/."""
    from mkdocs.structure.files import File

    queue = [(Path(f.abs_src_path), expand(Path(f.abs_src_path).read_text())) for f in files.documentation_pages()]
    seen = set()
    while queue:
        source, markdown = queue.pop()
        for _, real, _ in repo_links(markdown, source):
            if real in seen or not outside_docs(real) or not real.is_file():
                continue  # a missing target stays as written, and MkDocs reports it
            seen.add(real)
            files.append(File.generated(config, mounted_uri(real), abs_src_path=str(real)))
            if real.suffix == ".md":
                queue.append((real, real.read_text()))
    return files


def on_page_markdown(markdown, page, config, files):
    """Expand the include comments, and point every link to a repository file at where the site serves it: a file
    outside docs/ under repo/<its path>, a page of docs/ at its own place (so a served repository file may link to it)."""
    source = Path(page.file.abs_src_path)
    if source.is_relative_to(DOCS):
        markdown = expand(markdown)
    here = posixpath.dirname(page.file.src_uri)
    for target, real, anchor in repo_links(markdown, source):
        if not real.is_file() or not real.is_relative_to(REPO):
            continue  # left as written, and MkDocs reports it
        served = mounted_uri(real) if outside_docs(real) else real.relative_to(DOCS).as_posix()
        new = posixpath.relpath(served, here or ".") + (f"#{anchor}" if anchor else "")
        markdown = markdown.replace(f"]({target})", f"]({new})")
    return markdown
