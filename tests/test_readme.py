"""The README's snippets run, and CI runs the README's test command unchanged."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
SNIPPETS = re.findall(r"```python\n(.*?)```", README, flags=re.S)
pytestmark = pytest.mark.xdist_group("readme")  # the snippets build on each other: one worker runs them in order


@pytest.fixture(scope="module")
def shared_root(tmp_path_factory):
    return tmp_path_factory.mktemp("readme-minari")


@pytest.fixture
def minari_root(shared_root, monkeypatch):
    """The snippets run in order in one datasets folder (and working folder), as a reader would run them."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(shared_root))
    monkeypatch.chdir(shared_root)
    return shared_root


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_readme_python_snippet_runs(index, capsys):
    exec(compile(SNIPPETS[index], f"README.md snippet {index}", "exec"), {})


def test_readme_opens_with_two_commands_and_ci_runs_the_second():
    commands = re.findall(r"```bash\n(.*?)\n```", README, flags=re.S)
    install_and_run, install_and_test = commands[:2]
    assert install_and_run.endswith("ma-offline demo")
    assert install_and_test.endswith("python -m pytest")
    assert install_and_test in (ROOT / ".ci" / "run").read_text().splitlines()
