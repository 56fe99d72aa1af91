import json
import subprocess
import sys
import warnings

import minari
import numpy as np
import pytest
import torch

import ma_offline_envs
from ma_offline_envs import (
    DatasetCorruptedError,
    DatasetVersionError,
    UnknownDatasetError,
    build_dataset,
    list_datasets,
    load_dataset,
)
from ma_offline_envs.data import recipes, storage

ID = "cliffnav/random-v0"


@pytest.fixture
def dataset():
    return load_dataset(ID, progress=False)


def test_known_dataset_is_built_on_first_load_then_cached(minari_root):
    assert not storage.is_local(ID)
    first = load_dataset(ID, progress=False)
    assert storage.is_local(ID)
    data_file = minari_root / ID / "data" / storage.DATA_FILE
    built_at = data_file.stat().st_mtime_ns
    second = load_dataset(ID, build=False)
    assert data_file.stat().st_mtime_ns == built_at  # not rebuilt
    assert np.array_equal(first.rewards, second.rewards)


def test_paper_setting_100_uniform_random_episodes(dataset):
    assert dataset.num_episodes == 100
    assert dataset.agents == ["agent_0", "agent_1"]
    assert set(dataset.episode_behavior["agent_0"]) == {"uniform-random"}
    actions = np.concatenate([dataset.actions[a] for a in dataset.agents])
    counts = np.bincount(actions, minlength=3) / len(actions)
    assert np.all(np.abs(counts - 1 / 3) < 0.08)  # uniform over 3 actions (n ~ 640)
    assert dataset.default_actions == {"agent_0": 1, "agent_1": 1}


def test_same_bytes_every_build(tmp_path):
    a = build_dataset(ID, root=tmp_path / "a", progress=False)
    b = build_dataset(ID, root=tmp_path / "b", progress=False)
    digest = storage.file_sha256
    assert digest(a / "data" / storage.DATA_FILE) == digest(b / "data" / storage.DATA_FILE)


def test_seed_variants_differ_and_are_recorded():
    canonical = load_dataset(ID, progress=False)
    variant = load_dataset(ID, seed=3, progress=False)
    assert variant.dataset_id == "cliffnav/random-seed3-v0"
    assert variant.metadata["ma_offline_envs"]["recipe"]["seed"] == 3
    assert variant.episode_seeds != canonical.episode_seeds
    assert load_dataset("cliffnav/random-seed3-v0").episode_seeds == variant.episode_seeds
    with pytest.raises(ValueError, match="already names seed 3"):
        load_dataset("cliffnav/random-seed3-v0", seed=4)


def test_minari_reads_it_back_identically(dataset):
    md = minari.load_dataset(ID)
    assert md.total_episodes == 100 and md.total_steps == dataset.num_transitions
    for ours, theirs in zip(dataset.episodes(), md.iterate_episodes(), strict=True):
        for agent in dataset.agents:
            assert np.array_equal(ours.observations[agent], theirs.observations[agent])
            assert np.array_equal(ours.actions[agent], theirs.actions[agent])
        assert np.array_equal(ours.states, theirs.infos["state"])
        assert np.array_equal(ours.rewards, theirs.rewards)
        assert np.array_equal(ours.terminations, theirs.terminations)
        assert np.array_equal(ours.truncations, theirs.truncations)
    assert md.storage.metadata["ref_max_score"] == 6.0
    assert md.recover_environment().spec.id == "ma_offline_envs/CliffNav-v0"


def test_minari_cli_lists_and_shows_it(dataset, minari_root):
    env = {"MINARI_DATASETS_PATH": str(minari_root), "PATH": ""}
    minari_cli = [sys.executable, "-c", "from minari.cli import app; app()"]
    listed = subprocess.run([*minari_cli, "list", "local"], capture_output=True, text=True, env=env, check=True)
    assert ID in listed.stdout
    shown = subprocess.run([*minari_cli, "show", ID], capture_output=True, text=True, env=env, check=True)
    assert "uniform-random" in shown.stdout


def test_reference_scores_written_in(dataset):
    refs = dataset.reference_scores
    assert refs["ref_max_score"] == 6.0
    assert -15 < refs["ref_min_score"] < -10
    assert dataset.normalized_score(6.0) == pytest.approx(100.0)


def test_next_observations_never_cross_an_episode_boundary(dataset):
    ends = dataset.episode_starts[1:] - 1
    inner = np.setdiff1d(np.arange(dataset.num_transitions), ends)
    # within an episode the next row's state follows on
    assert np.array_equal(dataset.next_states[inner], dataset.states[inner + 1])
    # the last row of every episode is terminal or truncated, and its next state is that episode's own
    assert np.all(dataset.terminations[ends] | dataset.truncations[ends])
    assert not np.any(dataset.terminations[inner] | dataset.truncations[inner])
    for ep in dataset.episodes():
        last = dataset.episode_starts[ep.index + 1] - 1
        assert np.array_equal(dataset.next_states[last], ep.states[-1])


def test_terminations_and_truncations_stay_apart(dataset):
    assert not np.any(dataset.terminations & dataset.truncations)
    batch = dataset.transitions(np.flatnonzero(dataset.terminations))
    assert np.all(batch.not_done == 0)


def test_sample_is_reproducible_and_well_shaped(dataset):
    a = dataset.sample(256, np.random.default_rng(7))
    b = dataset.sample(256, np.random.default_rng(7))
    assert np.array_equal(a.actions["agent_1"], b.actions["agent_1"])
    assert len(a) == 256 and a.observations["agent_0"].shape == (256, 2) and a.states.shape == (256, 2)
    # rows are joint: every agent's columns come from the same transitions
    assert np.array_equal(a.observations["agent_0"], a.states)
    with pytest.raises(ValueError, match="batch_size"):
        dataset.sample(0, np.random.default_rng())


def test_episode_iteration_rebuilds_the_data(dataset):
    episodes = list(dataset.episodes())
    assert len(episodes) == dataset.num_episodes
    assert sum(len(ep) for ep in episodes) == dataset.num_transitions
    ep = dataset.episode(-1)
    assert ep.index == 99 and ep.observations["agent_0"].shape[0] == len(ep) + 1
    assert np.isclose(ep.episode_return, dataset.episode_returns[-1])
    with pytest.raises(IndexError):
        dataset.episode(100)


def test_torch_conversion(dataset):
    batch = dataset.sample(32, np.random.default_rng(0)).to_torch()
    assert batch.observations["agent_0"].dtype == torch.float32
    assert batch.actions["agent_0"].dtype == torch.int64
    assert batch.not_done.shape == (32,)
    everything = dataset.to_torch()
    assert everything.rewards.shape == (dataset.num_transitions,)


def test_unknown_id_suggests_close_ones():
    with pytest.raises(UnknownDatasetError, match="Did you mean 'cliffnav/random-v0'") as typo:
        load_dataset("cliffnav/randon-v0")
    assert "mamujoco/" not in str(typo.value)  # the likely fix alone, not the whole catalogue after it
    with pytest.raises(UnknownDatasetError, match="Known datasets: cliffnav/random-v0, ") as nothing_close:
        build_dataset("nothing/here-v0")
    assert "Did you mean" not in str(nothing_close.value)


def test_list_datasets_shows_known_and_local():
    before = {d.dataset_id: d for d in list_datasets()}
    assert before[ID].known and not before[ID].local
    load_dataset(ID, seed=5, progress=False)
    after = {d.dataset_id: d for d in list_datasets()}
    assert after["cliffnav/random-seed5-v0"].local and not after["cliffnav/random-seed5-v0"].known


def test_truncated_file_is_detected_by_checksum(dataset, minari_root):
    data_file = minari_root / ID / "data" / storage.DATA_FILE
    data_file.write_bytes(data_file.read_bytes()[:1000])
    with pytest.raises(DatasetCorruptedError, match="checksum"):
        load_dataset(ID)


def test_flipped_byte_is_detected(dataset, minari_root):
    data_file = minari_root / ID / "data" / storage.DATA_FILE
    raw = bytearray(data_file.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data_file.write_bytes(bytes(raw))
    with pytest.raises(DatasetCorruptedError):
        load_dataset(ID)


def test_missing_data_file_and_broken_metadata(dataset, minari_root):
    meta = minari_root / ID / "data" / "metadata.json"
    meta.write_text("{not json")
    with pytest.raises(DatasetCorruptedError, match="not valid JSON"):
        load_dataset(ID)
    build_dataset(ID, force=True, progress=False)
    (minari_root / ID / "data" / storage.DATA_FILE).unlink()
    with pytest.raises(DatasetCorruptedError, match="missing"):
        load_dataset(ID)


def test_incompatible_version_is_a_clear_error(dataset, minari_root):
    meta_path = minari_root / ID / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["ma_offline_envs"]["format_version"] = 99
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetVersionError, match="format version 99"):
        load_dataset(ID)
    meta["ma_offline_envs"]["format_version"] = storage.FORMAT_VERSION
    meta["minari_version"] = "0.1.0"
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetVersionError, match="Minari"):
        load_dataset(ID)


def test_force_rebuild_restores_a_corrupted_dataset(dataset, minari_root):
    data_file = minari_root / ID / "data" / storage.DATA_FILE
    data_file.write_bytes(b"garbage")
    build_dataset(ID, force=True, progress=False)
    assert np.array_equal(load_dataset(ID).rewards, dataset.rewards)


@pytest.mark.parametrize("failure", [KeyboardInterrupt, OSError])
def test_interrupted_build_leaves_nothing_behind(minari_root, monkeypatch, failure):
    def explode(self, metadata):  # fails once Minari has begun writing files
        raise failure("disk full" if failure is OSError else "")

    with monkeypatch.context() as patch:
        patch.setattr(minari.dataset.minari_storage.MinariStorage, "update_metadata", explode)
        with pytest.raises(failure):
            build_dataset(ID, progress=False)
    assert not (minari_root / ID).exists()
    assert not (minari_root / storage.STAGING_DIR).exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a half-written folder would warn "Misconfigured dataset"
        assert ID not in minari.list_local_datasets()
    assert load_dataset(ID, progress=False).num_episodes == 100


def test_foreign_minari_dataset_is_refused_clearly(minari_root):
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=0)
    buffer = EpisodeBuffer(observations=[obs, obs], actions=[0], rewards=[1.0], terminations=[True], truncations=[False])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers("single/cartpole-v0", [buffer], env="CartPole-v1")
    with pytest.raises(ma_offline_envs.DatasetError, match="not a multi-agent one"):
        load_dataset("single/cartpole-v0")


def test_recipe_registry_ids_follow_minari_rules():
    for dataset_id in recipes.DATASETS:
        namespace, name, version = minari.storage.local.parse_dataset_id(dataset_id)
        assert namespace and len(namespace) > 1 and version is not None


def test_committed_cards_match_fresh_builds():
    """Same ID and version, same bytes: the digests in datasets/cards/ hold for a fresh build."""
    from pathlib import Path

    from ma_offline_envs.data.card import card_markdown

    cards = Path(__file__).resolve().parents[1] / "datasets" / "cards"
    for dataset_id in ("cliffnav/random-v0", "cliffnav/random-1000-v0"):
        committed = (cards / (dataset_id.replace("/", "--") + ".md")).read_text()
        assert committed == card_markdown(load_dataset(dataset_id, progress=False))


def test_next_actions_stay_inside_the_episode(dataset):
    ends = dataset.episode_starts[1:] - 1
    assert not dataset.has_next_action[ends].any()
    inner = np.flatnonzero(dataset.has_next_action)
    for agent in dataset.agents:
        assert np.array_equal(dataset.next_actions[agent][inner], dataset.actions[agent][inner + 1])
    batch = dataset.transitions(inner[:5])
    assert batch.has_next_action.all()


def test_goal_episodes_are_recorded(dataset):
    success = dataset.episode_success
    assert success is not None and len(success) == dataset.num_episodes
    reached = [ep for ep in dataset.episodes() if ep.success]
    assert all(ep.rewards[-1] == 10.0 and ep.terminations[-1] for ep in reached)
    assert all(ep.rewards[-1] != 10.0 for ep in dataset.episodes() if not ep.success)


def test_normalized_score_falls_back_to_our_reference_copy():
    """SMAX datasets have no Gymnasium env spec, so Minari keeps no top-level ref_min/max_score: ours are used."""
    from ma_offline_envs.data.dataset import normalized_score

    ours_only = {"ma_offline_envs": {"reference_scores": {"ref_min_score": 1.0, "ref_max_score": 3.0}}}
    assert normalized_score(ours_only, 2.0, "x") == pytest.approx(50.0)
    both = {"ref_min_score": 0.0, "ref_max_score": 4.0, **ours_only}  # Minari's copy wins where it exists
    assert normalized_score(both, 3.0, "x") == pytest.approx(75.0)  # ours would give 100
    with pytest.raises(ValueError, match="x has no reference scores"):
        normalized_score({}, 2.0, "x")
