"""The documentation site: every Python example of docs/ runs, and its generated pages cover what they should.

A ```python block runs unless the line before it is ``<!-- norun: REASON -->``
(for examples that need an optional extra or hours). The blocks of a page run
in order in one namespace, as a reader runs the page, in a working folder of
their own; the pages share one temporary datasets folder, so that the
built-in datasets are built once.
"""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(p for p in DOCS.rglob("*.md") if "hooks" not in p.relative_to(DOCS).parts)
BLOCK = re.compile(r"^(<!-- norun(: [^>]*)? -->\n)?```python\n(.*?)^```", re.M | re.S)


def load_hook():
    spec = importlib.util.spec_from_file_location("docs_site_hook", DOCS / "hooks" / "site.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def blocks(page: Path) -> list[tuple[str, str | None]]:
    """(code, the norun reason or None) of every ```python block of a page, in order."""
    return [(m.group(3), m.group(2)[2:] if m.group(1) else None) for m in BLOCK.finditer(page.read_text())]


RUNNABLE = [page for page in PAGES if any(reason is None for _, reason in blocks(page))]


@pytest.fixture(scope="module")
def datasets_root(tmp_path_factory):
    return tmp_path_factory.mktemp("docs-minari")


@pytest.mark.parametrize("page", RUNNABLE, ids=[str(p.relative_to(DOCS)) for p in RUNNABLE])
def test_page_examples_run(page, datasets_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets_root))
    monkeypatch.chdir(tmp_path)
    environment = dict(os.environ)  # an example may trust a module for its process (create_dataset with "module:callable")
    namespace: dict = {}
    try:
        for index, (code, reason) in enumerate(blocks(page)):
            if reason is None:
                exec(compile(code, f"{page.relative_to(ROOT)} block {index}", "exec"), namespace)
    finally:
        os.environ.clear()
        os.environ.update(environment)


def test_norun_marks_say_why():
    """Every example that does not run says why (an optional extra, hours of work); none is silently dropped."""
    for page in PAGES:
        text = page.read_text()
        assert text.count("<!-- norun") == sum(reason is not None for _, reason in blocks(page)), f"{page}: a norun mark not before a block"
        for code, reason in blocks(page):
            if reason is not None:
                assert reason.strip(), f"{page}: a norun mark without a reason before\n{code}"


def test_every_dataset_card_is_on_a_page():
    prefixes = [m.group(1) for page in PAGES for m in re.finditer(r"^<!-- cards: (\S+) -->$", page.read_text(), re.M)]
    cards = sorted((ROOT / "datasets" / "cards").rglob("*.md"))
    assert cards
    hook = load_hook()
    shown = {path for prefix in prefixes for path in hook.card_files(prefix)}
    assert [c.relative_to(ROOT) for c in cards if c not in shown] == []


def test_include_comments_expand_and_headings_move_below_the_page():
    hook = load_hook()
    page = "# Page\n\n## Section\n\n<!-- docstring: ma_offline_envs/cliff_nav/cliff_nav.py -->\n"
    expanded = hook.expand(page)
    assert "<!-- docstring" not in expanded
    assert "\n### Cliff Navigation\n" in expanded and "\n##### Observations\n" in expanded
    assert "parallel_env(width=6" in expanded  # code blocks are kept as they are
    assert hook.demote("# a\n```python\n# a comment\n```\n", 2) == "### a\n```python\n# a comment\n```\n"
    cards = hook.expand("# Grid world\n\n<!-- cards: cliffnav -->\n")
    assert "## `cliffnav/random-v0`" in cards and "### Returns per behavior assignment" in cards
    with pytest.raises(ValueError, match="no dataset card"):
        hook.card_files("no-such-family")


def test_cli_reference_lists_every_command_with_its_options():
    import typer

    from ma_offline_envs.cli import app

    group = typer.main.get_command(app)
    context = group.context_class(group, info_name="ma-offline")
    reference = load_hook().cli_reference()
    assert "## `ma-offline`" in reference and "`--trust-module" in reference  # the options before any command
    for name in group.list_commands(context):
        command = group.get_command(context, name)
        if hasattr(command, "list_commands"):  # a group: one section per subcommand
            inner = command.context_class(command, info_name=name, parent=context)
            assert all(f"## `ma-offline {name} {sub}`" in reference for sub in command.list_commands(inner))
        else:
            assert f"## `ma-offline {name}`" in reference
    assert "`--steps" in reference and "`--episodes" in reference and "`--help`" not in reference


def test_site_pages_exist_for_the_nav():
    nav = re.findall(r"^\s*- (?:[^:\n]+: )?(\S+\.md)$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert nav
    served = [page for page in nav if page.startswith("repo/")]  # repository files, served by the hook
    assert [page for page in nav if page not in served and not (DOCS / page).is_file()] == []
    assert [page for page in served if not (ROOT / page.removeprefix("repo/")).is_file()] == []


@pytest.mark.slow
def test_site_builds_strictly(tmp_path):
    """The same build as .ci/run's; skipped without the docs extra."""
    for module in ("mkdocs", "material", "mkdocstrings_handlers.python"):
        pytest.importorskip(module)
    build = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert build.returncode == 0, build.stderr[-3000:]
    assert (tmp_path / "site" / "repo" / "learners" / "CONTRACT" / "index.html").is_file()
    assert "ma-offline train" in (tmp_path / "site" / "cli" / "index.html").read_text()


def test_readme_links_lead_to_files():
    """The README is mostly links into the site: each relative link names a file or folder of the repository."""
    readme = (ROOT / "README.md").read_text()
    targets = [t.partition("#")[0] for t in re.findall(r"\]\(([^)\s]+)\)", readme) if not re.match(r"^[a-z]+:|#", t)]
    assert targets
    assert [t for t in targets if not (ROOT / t).exists()] == []
