"""Start-up (issue 29): `import ma_offline_envs` and the CLI's --help, list and show import only what they need, and the
registries still fill in whichever order the packages are imported. Times are `benchmarks/start_and_open.py`'s job."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("gymnasium", "pettingzoo", "numpy")


def run(code: str, **env: str) -> str:
    """`code` in a fresh interpreter (nothing imported yet); its stdout."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ, **env})
    assert done.returncode == 0, done.stderr
    return done.stdout


def imported_after(code: str, names: tuple[str, ...], **env: str) -> list[str]:
    """Which of `names` are in sys.modules after `code` (which may print) ran in a fresh interpreter."""
    out = run(f"{code}\nimport sys; print('imported:', *(n for n in {names!r} if n in sys.modules))", **env)
    return out.splitlines()[-1].split()[1:]


def cli(*args: str) -> str:
    """Run `ma-offline ARGS` in-process in the fresh interpreter, as the console script does."""
    run_app = "from ma_offline_envs.cli import app\ntry:\n    app()\nexcept SystemExit:\n    pass"
    return f"import sys; sys.argv = ['ma-offline', *{list(args)!r}]\n{run_app}"


def test_import_leaves_gymnasium_pettingzoo_and_numpy_out():
    assert imported_after("import ma_offline_envs", HEAVY) == []


def test_help_list_and_show_import_nothing_they_do_not_need(minari_root):
    # plain click help: Typer's rich help imports a Markdown parser (rich.markdown, markdown_it), about 0.15 CPU-s
    assert imported_after(cli("--help"), (*HEAVY, "minari", "h5py", "rich.markdown", "markdown_it")) == []
    # `list` needs neither the datasets' libraries nor the plug-ins' commands (the learners')
    assert imported_after(cli("list"), (*HEAVY, "minari", "h5py", "learners")) == []
    run("import ma_offline_envs; ma_offline_envs.build_dataset('cliffnav/random-v0', progress=False)")
    assert "pettingzoo" not in imported_after(cli("show", "cliffnav/random-v0"), HEAVY)  # a card needs no environment


MAKE_ALL = """
parallel = pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0")
aec = pettingzoo.make("aec", "ma_offline_envs/cliff_nav-v0")
joint = gymnasium.make("ma_offline_envs/CliffNav-v0")
print(type(parallel).__name__, type(aec).__name__, joint.spec.id)
"""


@pytest.mark.parametrize(
    "imports",
    [
        "import ma_offline_envs, pettingzoo, gymnasium",
        "import ma_offline_envs, gymnasium, pettingzoo",
        "import pettingzoo, ma_offline_envs, gymnasium",
        "import gymnasium, ma_offline_envs, pettingzoo",
        "import pettingzoo.utils, ma_offline_envs, gymnasium",
    ],
)
def test_every_import_order_registers_both_registries(imports):
    out = run(imports + MAKE_ALL)
    assert out.split() == ["CliffNavEnv", "OrderEnforcingWrapper", "ma_offline_envs/CliffNav-v0"]


def test_gymnasium_alone_makes_the_joint_view():
    code = "import ma_offline_envs, gymnasium\nenv = gymnasium.make('ma_offline_envs/HalfCheetah-2x3-Joint-v0')\nprint(env.spec.id)"
    assert run(code).split() == ["ma_offline_envs/HalfCheetah-2x3-Joint-v0"]


def test_the_import_hook_leaves_once_both_registries_are_filled():
    code = """
import sys, warnings
import ma_offline_envs
from ma_offline_envs import registration
hooked = [registration._hook in sys.meta_path]
import gymnasium
hooked.append(registration._hook in sys.meta_path)  # PettingZoo's part still waits
import pettingzoo
hooked.append(registration._hook in sys.meta_path)
with warnings.catch_warnings():
    warnings.simplefilter("error")  # registering again would warn about overrides
    registration.register_all()
hooked.append(registration._hook in sys.meta_path)
known = all(i in pettingzoo.parallel_registry and i in pettingzoo.aec_registry for i in registration.PETTINGZOO_ENVS)
print(hooked, known and all(i in gymnasium.registry for i in registration.GYMNASIUM_ENVS))
"""
    assert run(code).strip() == "[True, True, False, False] True"


def test_lazy_names_of_the_package():
    code = "from ma_offline_envs import default_action, make_parallel_env\nenv = make_parallel_env('ma_offline_envs/cliff_nav-v0')\n"
    assert run(code + "print(default_action(env, env.possible_agents[0]))").strip() == "1"
    import ma_offline_envs

    assert {"default_action", "make_parallel_env", "load_dataset"} <= set(dir(ma_offline_envs))
    with pytest.raises(AttributeError):
        ma_offline_envs.no_such_name  # noqa: B018


def test_datasets_root_is_minaris(tmp_path):
    code = (
        "from minari.storage.datasets_root_dir import get_dataset_path\nfrom ma_offline_envs.data.layout import datasets_root\n"
        "print(get_dataset_path() == datasets_root(), datasets_root().is_dir())"
    )
    assert run(code, MINARI_DATASETS_PATH=str(tmp_path / "given")).split() == ["True", "True"]
    home = {"HOME": str(tmp_path / "home"), "MINARI_DATASETS_PATH": ""}
    assert run("import os; os.environ.pop('MINARI_DATASETS_PATH')\n" + code, **home).split() == ["True", "True"]
    assert Path(tmp_path / "home" / ".minari" / "datasets").is_dir()


def test_options_given_are_still_checked_by_typer(tmp_path):
    from typer.testing import CliRunner

    from ma_offline_envs.cli import app

    runner = CliRunner()
    assert runner.invoke(app, ["list", "--root", str(tmp_path)]).exit_code == 0
    bad = runner.invoke(app, ["show", "cliffnav/random-v0", "--seed", "one", "--no-build"])
    assert bad.exit_code == 2 and "--seed" in bad.output
