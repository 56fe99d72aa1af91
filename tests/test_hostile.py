"""Attacks of issue 26 on the datasets root, run folders and the CLI: one test (or more) per numbered point of the issue.

Each test plants what a hostile or careless user would, runs the command, and asserts that nothing outside was
touched, that no user file was lost, that no code ran, and that the failure is one `error:` line with exit code 1.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ma_offline_envs import create_dataset, load_dataset
from ma_offline_envs.cli import app
from ma_offline_envs.data import storage
from ma_offline_envs.data.files import UnsafePathError, contained
from ma_offline_envs.envs import TRUSTED_MODULES_VARIABLE, UntrustedEnvironmentError, make_parallel_env, trust_modules

ENV = "ma_offline_envs/cliff_nav-v0"
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_one_line_error(result, *fragments):
    """Exit code 1, an `error:` line, no traceback."""
    assert result.exit_code == 1, result.output
    assert "error:" in result.output and "Traceback" not in result.output, result.output
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    text = " ".join(result.output.split())
    for fragment in fragments:
        assert fragment in text, result.output


def create(dataset_id, *extra, episodes=2):
    return invoke("create", ENV, "--id", dataset_id, "--episodes", episodes, *extra)


@pytest.fixture
def outside(tmp_path):
    """A folder beside the datasets root, with a subfolder and a file of the user's."""
    folder = tmp_path / "outside"
    (folder / "existing").mkdir(parents=True)
    (folder / "existing" / "keep.txt").write_text("keep me")
    return folder


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# --- the one check every writer uses --------------------------------------------------------------------------------


def test_contained_refuses_links_and_climbing_out_and_allows_real_new_paths(tmp_path, outside):
    base = tmp_path / "base"
    (base / "real").mkdir(parents=True)
    (base / "link").symlink_to(outside, target_is_directory=True)
    (base / "inner-link").symlink_to(base / "real", target_is_directory=True)
    (base / "file-link").symlink_to(outside / "existing" / "keep.txt")
    assert contained(base / "real" / "new" / "deeper.txt", base) == base.resolve() / "real" / "new" / "deeper.txt"
    for bad in ("link/x", "link", "inner-link/x", "file-link", "../outside/x", "real/../../outside"):
        with pytest.raises(UnsafePathError):
            contained(base / bad, base)
    with pytest.raises(UnsafePathError):
        contained(base, base)  # strictly inside
    with pytest.raises(UnsafePathError, match="outside"):
        contained(outside / "x", base)
    (tmp_path / "alias").symlink_to(base, target_is_directory=True)  # the folder itself may be a link: the user chose it
    assert contained(tmp_path / "alias" / "real" / "x", tmp_path / "alias") == base.resolve() / "real" / "x"


# --- 1. staging and lock folders that are links ---------------------------------------------------------------------


@pytest.mark.parametrize("folder", [storage.STAGING_DIR, storage.LOCKS_DIR])
def test_1_create_refuses_a_staging_or_lock_folder_that_is_a_link(minari_root, outside, folder):
    minari_root.mkdir(parents=True)
    (minari_root / folder).symlink_to(outside, target_is_directory=True)
    assert_one_line_error(create("mine/stg-v0"), "is a symbolic link")
    assert tree(outside) == ["existing", "existing/keep.txt"]  # no staging data, no lock file written outside
    assert not (minari_root / "mine" / "stg-v0").exists()


def test_1_build_refuses_a_linked_staging_folder_and_a_linked_lock_file(minari_root, outside):
    minari_root.mkdir(parents=True)
    (minari_root / storage.STAGING_DIR).symlink_to(outside, target_is_directory=True)
    assert_one_line_error(invoke("build", "cliffnav/random-v0"), "is a symbolic link")
    (minari_root / storage.STAGING_DIR).unlink()
    lock = storage.datasets_root() / storage.LOCKS_DIR / storage.build_lock("cliffnav/random-v0").name
    lock.parent.mkdir(exist_ok=True)
    lock.unlink(missing_ok=True)  # the refused build's own lock
    lock.symlink_to(outside / "planted.lock")
    assert_one_line_error(invoke("build", "cliffnav/random-v0"), "is a symbolic link")
    assert tree(outside) == ["existing", "existing/keep.txt"]
    assert not (minari_root / "cliffnav" / "random-v0").exists()


# --- 2. doctor through a linked staging folder ----------------------------------------------------------------------


def test_2_doctor_never_deletes_through_a_linked_staging_folder(minari_root):
    assert create("victimns/keep-v0", episodes=3).exit_code == 0
    (minari_root / storage.STAGING_DIR).symlink_to(minari_root / "victimns", target_is_directory=True)
    assert_one_line_error(invoke("doctor"), "is a symbolic link")
    assert load_dataset("victimns/keep-v0").num_episodes == 3
    assert_one_line_error(create("mine/next-v0"), "is a symbolic link")  # nor does the next write clean through it
    assert load_dataset("victimns/keep-v0").num_episodes == 3


# --- 3. --force onto a link ------------------------------------------------------------------------------------------


def test_3_force_onto_a_linked_dataset_or_namespace_deletes_nothing(minari_root):
    assert create("mine/victim-v0", episodes=3).exit_code == 0
    (minari_root / "other").mkdir()
    (minari_root / "other" / "alias-v0").symlink_to(minari_root / "mine" / "victim-v0", target_is_directory=True)
    (minari_root / "aliasns").symlink_to(minari_root / "mine", target_is_directory=True)
    assert_one_line_error(create("other/alias-v0", "--force"), "is a symbolic link")
    assert_one_line_error(create("aliasns/victim-v0", "--force"), "is a symbolic link")
    assert_one_line_error(invoke("delete", "aliasns/victim-v0"), "is a symbolic link")
    assert load_dataset("mine/victim-v0").num_episodes == 3
    assert (minari_root / "other" / "alias-v0").is_symlink()


# --- 5. a dataset's metadata names code -----------------------------------------------------------------------------


def make_cliff(**kwargs):
    """A third-party-style entry point (test_hostile:make_cliff)."""
    return make_parallel_env(ENV, **kwargs)


def _rename_environment(dataset_id: str, env_id: str, env_kwargs: dict) -> None:
    """Edit the dataset's environment and recompute its manifest with the package's own function, as an attacker can."""
    path = storage.dataset_dir(dataset_id) / "data" / "metadata.json"
    metadata = json.loads(path.read_text())
    ours = metadata[storage.METADATA_KEY]
    ours["pettingzoo_env_id"], ours["env_kwargs"] = env_id, env_kwargs
    ours["checksum"]["metadata_digest"] = storage.manifest_digest(metadata)
    path.write_text(json.dumps(metadata))
    storage.check_dataset(dataset_id)  # it passes every checksum: the manifest is not a signature


def test_5_a_dataset_that_names_os_system_runs_nothing(minari_root, tmp_path, monkeypatch):
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    marker = tmp_path / "marker"
    create_dataset("mine/evil-v0", ENV, episodes=2, progress=False)
    _rename_environment("mine/evil-v0", "os:system", {"command": f"echo PWNED > {marker}"})
    result = invoke("train", "bc", "mine/evil-v0", "--steps", 5, "--eval-every", 5, "--eval-episodes", 1, "--out", tmp_path / "run")
    assert_one_line_error(result, "refusing to call 'os:system'", "--trust-module os")
    with pytest.raises(UntrustedEnvironmentError, match="os:system"):
        load_dataset("mine/evil-v0").make_env()
    assert not marker.exists()


def test_5_a_third_party_environment_needs_its_module_trusted(minari_root, monkeypatch):
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    create_dataset("mine/third-v0", ENV, episodes=2, progress=False)
    _rename_environment("mine/third-v0", "test_hostile:make_cliff", {"width": 7})
    dataset = load_dataset("mine/third-v0")
    with pytest.raises(UntrustedEnvironmentError, match="test_hostile:make_cliff"):
        dataset.make_env()
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "other,test_hostile")
    assert dataset.make_env().width == 7
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    assert invoke("--trust-module", "test_hostile", "show", "mine/third-v0").exit_code == 0  # the CLI flag
    assert dataset.make_env().width == 7
    with pytest.raises(ValueError, match="module name"):
        trust_modules("../evil")
    # the package's own environment modules are always trusted; its other modules are not
    assert make_parallel_env("ma_offline_envs.cliff_nav:parallel_env", width=5).width == 5
    with pytest.raises(UntrustedEnvironmentError):
        make_parallel_env("ma_offline_envs.data.api:delete_dataset", dataset_id="mine/third-v0")
    assert np.isfinite(load_dataset("mine/third-v0").rewards).all()
