import itertools
import textwrap

import numpy as np
import pytest
import torch
from gymnasium import spaces

import learners
import ma_offline_envs
from learners import CheckpointError, LearnerSpec, TrainConfig
from learners.cast_bcq_discrete import CastBCQDiscrete
from learners.common.training import RunMismatchError

DISCRETE = ["cast-bcq", "bcq", "i-bcq", "i-icq"]
ENV = "ma_offline_envs/cliff_nav-v0"
CELLS = [np.array([x, y]) for x in range(6) for y in range(4)]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return ma_offline_envs.load_dataset("cliffnav/random-v0", seed=3, root=tmp_path_factory.mktemp("m"), progress=False)


@pytest.fixture(scope="module")
def spec(dataset):
    return LearnerSpec.from_dataset(dataset)


def actions_everywhere(learner):
    return [learner.act({"agent_0": c, "agent_1": c}) for c in CELLS]


@pytest.mark.parametrize("name", DISCRETE)
def test_trains_a_few_hundred_updates_without_nan(name, spec, dataset):
    learner = learners.make(name, spec, seed=0)
    assert isinstance(learner, learners.Learner)
    rng = np.random.default_rng(0)
    for _ in range(200):
        metrics = learner.update(dataset.sample(64, rng).to_torch())
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    action = learner.act({"agent_0": CELLS[0], "agent_1": CELLS[0]})
    assert all(spec.action_spaces[a].contains(v) for a, v in action.items())


@pytest.mark.parametrize("name", ["cast-bcq", "i-bcq", "i-icq"])
def test_decentralized_learners_act_on_their_own_observation(name, spec, dataset):
    learner = learners.make(name, spec, seed=1)
    rng = np.random.default_rng(1)
    for _ in range(100):
        learner.update(dataset.sample(64, rng).to_torch())
    assert learner.decentralized
    for mine, other_a, other_b in itertools.islice(itertools.product(CELLS, CELLS, CELLS), 0, None, 97):
        first = learner.act({"agent_0": mine, "agent_1": other_a})["agent_0"]
        second = learner.act({"agent_0": mine, "agent_1": other_b})["agent_0"]
        assert first == second
        first = learner.act({"agent_1": mine, "agent_0": other_a})["agent_1"]
        second = learner.act({"agent_1": mine, "agent_0": other_b})["agent_1"]
        assert first == second


def test_centralized_bcq_says_it_is_not_decentralized(spec):
    assert not learners.make("bcq", spec).decentralized


@pytest.mark.parametrize("name", DISCRETE)
def test_save_and_load_give_identical_actions(name, spec, dataset, tmp_path):
    trained = learners.make(name, spec, seed=2)
    rng = np.random.default_rng(2)
    for _ in range(150):
        trained.update(dataset.sample(64, rng).to_torch())
    trained.save(tmp_path / "ckpt.pt")
    fresh = learners.make(name, spec, seed=99)
    assert actions_everywhere(fresh) != actions_everywhere(trained) or name == "i-icq"
    fresh.load(tmp_path / "ckpt.pt")
    assert actions_everywhere(fresh) == actions_everywhere(trained)
    # loaded learners keep training identically
    batch = dataset.sample(64, np.random.default_rng(5)).to_torch()
    a, b = trained.update(batch), fresh.update(batch)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_corrupted_and_mismatched_checkpoints_are_clear_errors(spec, tmp_path):
    learner = learners.make("cast-bcq", spec)
    learner.save(tmp_path / "ok.pt")
    broken = tmp_path / "broken.pt"
    broken.write_bytes((tmp_path / "ok.pt").read_bytes()[:200])
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        learners.make("cast-bcq", spec).load(broken)
    with pytest.raises(CheckpointError, match="holds a 'cast-bcq' learner"):
        learners.make("i-bcq", spec).load(tmp_path / "ok.pt")
    with pytest.raises(CheckpointError, match="other hyperparameters"):
        learners.make("cast-bcq", spec, hidden=(32,)).load(tmp_path / "ok.pt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        learner.load(tmp_path / "missing.pt")


def spec_for(n_agents: int, n_actions: int = 3, default: int = 1) -> LearnerSpec:
    agents = [f"agent_{i}" for i in range(n_agents)]
    return LearnerSpec(
        agents=agents,
        observation_spaces={a: spaces.MultiDiscrete([2, 2]) for a in agents},
        action_spaces={a: spaces.Discrete(n_actions) for a in agents},
        state_space=spaces.MultiDiscrete([2, 2]),
        default_actions={a: np.array(default) for a in agents},
    )


def data_teams(actions: torch.Tensor) -> torch.Tensor:
    """partners="data": every agent scores the dataset's joint action, (N, B) -> (N, B, N)."""
    n, b = actions.shape
    return actions.T.unsqueeze(0).expand(n, b, n)


def test_counterfactual_target_two_agents_by_hand():
    """Eq. 8 for N = 2 with the dataset's partners: subteams of the other agent are {} and {other}."""
    learner = CastBCQDiscrete(spec_for(2), partners="data")
    q = torch.arange(9, dtype=torch.float32).view(1, 9) ** 2  # Q(a0, a1) = (3 * a0 + a1)^2
    actions = torch.tensor([[2], [0]])  # agent_0 took 2, agent_1 took 0; default is 1

    def Q(a0, a1):
        return float((3 * a0 + a1) ** 2)

    delta_0 = ((Q(2, 0) - Q(1, 0)) + (Q(2, 1) - Q(1, 1))) / 2  # other kept / other masked to default
    delta_1 = ((Q(2, 0) - Q(2, 1)) + (Q(1, 0) - Q(1, 1))) / 2
    got = learner.counterfactual(q, data_teams(actions))
    assert got[:, 0].tolist() == pytest.approx([delta_0, delta_1])
    assert (delta_0, delta_1) == (30.0, -10.0)  # (27 + 33) / 2 and (-13 - 7) / 2


def test_counterfactual_target_three_agents_by_hand():
    """N = 3: the 4 subteams of the two others are enumerated (4 <= M = 6)."""
    learner = CastBCQDiscrete(spec_for(3, n_actions=2, default=0), partners="data")
    values = torch.tensor([1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0])  # Q(a) = 2^(4 a0 + 2 a1 + a2)
    q = values.view(1, 8)
    actions = torch.tensor([[1], [1], [1]])

    def Q(a0, a1, a2):
        return float(2 ** (4 * a0 + 2 * a1 + a2))

    # agent_0 with others (1, 1) and subteams {}, {1}, {2}, {1, 2} masked to 0
    others = [(1, 1), (1, 0), (0, 1), (0, 0)]
    delta_0 = sum(Q(1, b, c) - Q(0, b, c) for b, c in others) / 4
    assert delta_0 == (128 - 8 + 64 - 4 + 32 - 2 + 16 - 1) / 4
    got = learner.counterfactual(q, data_teams(actions))
    assert float(got[0, 0]) == pytest.approx(delta_0)
    delta_2 = sum(Q(a, b, 1) - Q(a, b, 0) for a, b in [(1, 1), (0, 1), (1, 0), (0, 0)]) / 4
    assert float(got[2, 0]) == pytest.approx(delta_2)


def test_without_subteams_only_the_empty_subteam_counts():
    learner = CastBCQDiscrete(spec_for(2), subteams=False)
    q = torch.arange(9, dtype=torch.float32).view(1, 9) ** 2
    got = learner.counterfactual(q, data_teams(torch.tensor([[2], [0]])))
    assert got[:, 0].tolist() == [36.0 - 9.0, 36.0 - 49.0]


def test_sampled_subteams_for_many_agents_average_to_the_enumeration():
    enumerated = CastBCQDiscrete(spec_for(4, n_actions=2, default=0), subteam_samples=8)  # 2^3 = 8 subteams listed
    sampled = CastBCQDiscrete(spec_for(4, n_actions=2, default=0), subteam_samples=6, seed=0)  # 8 > 6: sampled
    assert enumerated.enumerated_subteams is not None and sampled.enumerated_subteams is None
    q = torch.randn(1, 16, generator=torch.Generator().manual_seed(0)).expand(4000, 16)
    actions = torch.ones(4, 4000, dtype=torch.long)
    exact = enumerated.counterfactual(q[:1], data_teams(actions[:, :1]))[:, 0]
    estimate = sampled.counterfactual(q, data_teams(actions)).mean(dim=1)
    assert torch.allclose(estimate, exact, atol=0.1)


def with_known_policies(learner: CastBCQDiscrete, q_individual: list[list[float]], bc_logits: list[list[float]]) -> CastBCQDiscrete:
    """A learner built with hidden=() whose Q~_i(o, .) and G_i(. | o) are the given constants at every o."""
    with torch.no_grad():
        for net, values in ((learner.q_individual, q_individual), (learner.bc, bc_logits)):
            net.weights[0].zero_()
            net.biases[0].copy_(torch.tensor(values).unsqueeze(1))
    return learner


def one_observation(n_agents: int) -> dict[str, np.ndarray]:
    return {f"agent_{i}": np.array([[0, 1]]) for i in range(n_agents)}


def test_policy_partners_two_agents_by_hand():
    """partners="policy": the other agent plays its BCQ-filtered argmax of Q~_j, then is masked or not."""
    learner = with_known_policies(
        CastBCQDiscrete(spec_for(2), hidden=(), partners="policy"),
        q_individual=[[5.0, 0.0, 0.0], [9.0, 0.0, 3.0]],  # agent_0's policy: 0; agent_1's best value, 0, is filtered out
        bc_logits=[[0.0, 0.0, 0.0], [-10.0, 0.0, 0.0]],  # G_1(0) / max G_1 = e^-10 < 0.3, so agent_1's policy: 2
    )
    obs = learner.encoder.stacked(one_observation(2))
    assert learner.policy_actions(obs)[:, 0].tolist() == [0, 2]
    actions = torch.tensor([[2], [0]])  # dataset: agent_0 took 2, agent_1 took 0; default 1
    teams = learner.partner_teams(obs, actions)
    assert teams[:, 0].tolist() == [[2, 2], [0, 0]]  # agent i keeps its own dataset action

    def Q(a0, a1):
        return float((3 * a0 + a1) ** 2)

    q = torch.tensor([[Q(a0, a1) for a0 in range(3) for a1 in range(3)]])
    delta_0 = ((Q(2, 2) - Q(1, 2)) + (Q(2, 1) - Q(1, 1))) / 2  # partner at its policy's 2 / masked to default
    delta_1 = ((Q(0, 0) - Q(0, 1)) + (Q(1, 0) - Q(1, 1))) / 2  # partner at its policy's 0 / masked
    assert (delta_0, delta_1) == (36.0, -4.0)
    assert learner.counterfactual(q, teams)[:, 0].tolist() == pytest.approx([delta_0, delta_1])
    assert learner.counterfactual(q, data_teams(actions))[:, 0].tolist() == pytest.approx([30.0, -10.0])  # the data reading


def test_policy_partners_three_agents_by_hand():
    learner = with_known_policies(
        CastBCQDiscrete(spec_for(3, n_actions=2, default=0), hidden=(), partners="policy"),
        q_individual=[[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]],  # policies 0, 1, 0
        bc_logits=[[0.0, 0.0]] * 3,
    )
    obs = learner.encoder.stacked(one_observation(3))
    actions = torch.tensor([[1], [1], [1]])
    teams = learner.partner_teams(obs, actions)
    assert teams[:, 0].tolist() == [[1, 1, 0], [0, 1, 0], [0, 1, 1]]

    def Q(a0, a1, a2):
        return float(2 ** (4 * a0 + 2 * a1 + a2))

    q = torch.tensor([[Q(*a) for a in itertools.product(range(2), repeat=3)]])
    # agent_0: partners (1, 0), subteams {}, {1}, {2}, {1, 2} give (1, 0), (0, 0), (1, 0), (0, 0)
    delta_0 = sum(Q(1, b, c) - Q(0, b, c) for b, c in [(1, 0), (0, 0), (1, 0), (0, 0)]) / 4
    delta_1 = Q(0, 1, 0) - Q(0, 0, 0)  # both partners' policies are the default already
    delta_2 = sum(Q(a, b, 1) - Q(a, b, 0) for a, b in [(0, 1), (0, 0), (0, 1), (0, 0)]) / 4
    assert (delta_0, delta_1, delta_2) == (37.5, 3.0, 2.5)
    assert learner.counterfactual(q, teams)[:, 0].tolist() == pytest.approx([delta_0, delta_1, delta_2])


def test_joint_support_partners_play_a_supported_joint_action_with_the_own_action():
    learner = with_known_policies(
        CastBCQDiscrete(spec_for(3, n_actions=2, default=0), hidden=(), joint_support=True, partners="policy"),
        q_individual=[[1.0, 0.0], [0.0, 1.0], [0.0, 2.0]],  # policies 0, 1, 1
        bc_logits=[[0.0, 0.0]] * 3,
    )
    obs = learner.encoder.stacked(one_observation(3))
    actions = torch.tensor([[1], [1], [1]])
    supported = torch.zeros(1, 8, dtype=torch.bool)
    supported[0, learner.joint.index(torch.tensor([[1, 0, 0], [1, 1, 0], [0, 0, 1]]))] = True
    teams = learner.partner_teams(obs, actions, supported)
    # agent_0 (a_0 = 1): supported (1, 0, 0) and (1, 1, 0); partners' Q~ sums 0 + 0 and 1 + 0: (1, 1, 0)
    # agent_1 (a_1 = 1): only (1, 1, 0) holds a_1 = 1; agent_2 (a_2 = 1): only (0, 0, 1)
    assert teams[:, 0].tolist() == [[1, 1, 0], [1, 1, 0], [0, 0, 1]]
    nothing = learner.partner_teams(obs, actions, torch.zeros(1, 8, dtype=torch.bool))
    assert nothing.tolist() == learner.partner_teams(obs, actions).tolist()  # no support: the partners' own policies


@pytest.mark.parametrize("partners", ["joint", "policy", "data"])
@pytest.mark.parametrize(
    "flags",
    [{}, {"csaa": False}, {"subteams": False}, {"clipped_double_q": False}, {"joint_support": True}, {"counterfactual_from_target": True}],
)
def test_ablations_train_with_either_partner_reading(partners, flags, spec, dataset):
    learner = learners.make("cast-bcq", spec, seed=0, partners=partners, **flags)
    rng = np.random.default_rng(0)
    for _ in range(20):
        metrics = learner.update(dataset.sample(32, rng).to_torch())
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics


def test_partners_must_be_named(spec):
    with pytest.raises(ValueError, match="partners"):
        CastBCQDiscrete(spec, partners="behavior")


def test_ablation_flags_change_the_networks(spec):
    assert CastBCQDiscrete(spec).q_joint.members == 2
    assert CastBCQDiscrete(spec, clipped_double_q=False).q_joint.members == 1


def test_registry_suggests_names_and_accepts_registered_learners(spec):
    with pytest.raises(KeyError, match="Did you mean 'cast-bcq'"):
        learners.make("cast-bqc", spec)
    learners.register("always-stay", lambda spec, seed=0: "a learner")
    assert learners.make("always-stay", spec) == "a learner"
    assert learners.available()["always-stay"] == "registered"


def test_third_party_learner_found_through_entry_points(spec, tmp_path, monkeypatch):
    package = tmp_path / "third_party_learner.py"
    package.write_text(
        textwrap.dedent(
            """
            class StayLearner:
                decentralized = True
                def __init__(self, spec, seed=0, **config):
                    self.spec = spec
                def act(self, observations):
                    return {a: 1 for a in self.spec.agents}
            """
        )
    )
    dist = tmp_path / "third_party_learner-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: third-party-learner\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{learners.ENTRY_POINT_GROUP}]\nstay = third_party_learner:StayLearner\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "entry point" in learners.available()["stay"]
    learner = learners.make("stay", spec)
    result = learners.evaluate(learner, ENV, episodes=2)
    assert result.returns == [-30.0, -30.0] and result.success_rate == 0.0


class Scripted:
    """Not a learner at all: the harness needs only act()."""

    def act(self, observations):
        x, y = observations["agent_0"]
        return {"agent_0": 2 if x < 5 else 1, "agent_1": 2 if y < 3 else 1}


def test_evaluation_harness_on_a_scripted_optimal_policy():
    result = learners.evaluate(Scripted(), ENV, episodes=3, seed=7)
    assert result.returns == [6.0, 6.0, 6.0] and result.success_rate == 1.0 and result.std == 0.0
    with pytest.raises(ValueError):
        learners.evaluate(Scripted(), ENV, episodes=0)


def test_training_loop_logs_checkpoints_and_resumes_identically(spec, dataset, tmp_path):
    config = TrainConfig(steps=300, batch_size=64, eval_every=100, eval_episodes=2, seed=4)
    whole = learners.train(learners.make("cast-bcq", spec, seed=4), dataset, config, learner_name="cast-bcq", out_dir=tmp_path / "whole")
    assert [row["step"] for row in whole] == [100, 200, 300]

    half = TrainConfig(steps=200, batch_size=64, eval_every=100, eval_episodes=2, seed=4)
    learners.train(learners.make("cast-bcq", spec, seed=4), dataset, half, learner_name="cast-bcq", out_dir=tmp_path / "split")
    resumed_learner = learners.make("cast-bcq", spec, seed=123)  # its own init is overwritten by the checkpoint
    resumed = learners.train(resumed_learner, dataset, config, learner_name="cast-bcq", out_dir=tmp_path / "split")
    # the 200-step run's final evaluation ran the controls (controls="final"); extending it keeps them, and changes nothing else
    controls = {f"{c}_{k}" for c in ("vae_mode", "joint_greedy") for k in ("return_mean", "return_std", "success_rate")}
    assert controls <= set(resumed[1]) and controls.isdisjoint(whole[1])
    assert [{k: v for k, v in row.items() if k not in controls or row["step"] == 300} for row in resumed] == whole
    assert controls <= set(whole[2])  # the last evaluation of either
    assert (tmp_path / "whole" / "config.json").exists()


def test_learners_of_one_seed_train_on_the_same_batches(spec, dataset):
    """The benchmark's pairing by seed: the batches depend on the run's seed, not on the learner."""

    def batches_seen(name: str, seed: int) -> list[torch.Tensor]:
        learner, seen = learners.make(name, spec, seed=0), []
        update = learner.update

        def recording_update(batch):
            parts = (batch.observations["agent_0"], batch.actions["agent_1"], batch.rewards)
            seen.append(torch.cat([part.flatten().float() for part in parts]))
            return update(batch)

        learner.update = recording_update
        learners.train(learner, dataset, TrainConfig(steps=4, batch_size=16, eval_every=4, eval_episodes=1, seed=seed), learner_name=name)
        return seen

    independent, centralized, other_seed = batches_seen("i-bcq", 4), batches_seen("bcq", 4), batches_seen("i-bcq", 5)
    assert len(independent) == 4 and all(torch.equal(a, b) for a, b in zip(independent, centralized, strict=True))
    assert not any(torch.equal(a, b) for a, b in zip(independent, other_seed, strict=True))


class Interrupted(Exception):
    pass


def test_a_run_stopped_between_evaluations_resumes_to_the_same_record(spec, dataset, tmp_path):
    """Stopped at update 250 of 300 (after the checkpoint at 200), then resumed: the same history and progress.csv, controls included."""
    config = TrainConfig(steps=300, batch_size=64, eval_every=100, eval_episodes=2, seed=4)
    whole = learners.train(learners.make("cast-bcq", spec, seed=4), dataset, config, learner_name="cast-bcq", out_dir=tmp_path / "whole")
    stopped = learners.make("cast-bcq", spec, seed=4)
    update, count = stopped.update, iter(range(1, 10**6))

    def update_until_250(batch):
        if next(count) > 250:
            raise Interrupted
        return update(batch)

    stopped.update = update_until_250
    with pytest.raises(Interrupted):
        learners.train(stopped, dataset, config, learner_name="cast-bcq", out_dir=tmp_path / "stopped")
    resumed = learners.train(
        learners.make("cast-bcq", spec, seed=123), dataset, config, learner_name="cast-bcq", out_dir=tmp_path / "stopped"
    )
    assert resumed == whole
    assert (tmp_path / "stopped" / "progress.csv").read_text() == (tmp_path / "whole" / "progress.csv").read_text()


def test_cast_bcq_stays_successful_on_the_1000_episode_data(tmp_path):
    """Regression: on cliffnav/random-1000-v0 the greedy policy, once it reaches the goal, keeps reaching it to 2000 updates.

    The grid world and the greedy policy are deterministic, so one evaluation
    episode decides; evaluated every 100 updates (about 15 s in all).
    """
    data = ma_offline_envs.load_dataset("cliffnav/random-1000-v0", root=tmp_path, progress=False)
    assert data.episode_success.sum() >= 1  # without a goal episode nobody can learn the goal
    learner = learners.make("cast-bcq", LearnerSpec.from_dataset(data), seed=0)
    config = TrainConfig(steps=2000, batch_size=128, eval_every=100, eval_episodes=1, seed=0)
    success = [row["success_rate"] == 1.0 for row in learners.train(learner, data, config, learner_name="cast-bcq")]
    assert any(success), success
    assert all(success[success.index(True) :]), success


# --- Eq. 8 with the paper's partners: the joint policy pi(o) -------------------------------------------------------------


def test_joint_partners_two_agents_by_hand():
    """partners="joint" (the default): the others play pi(o), the joint critic's best candidate joint action at o."""
    learner = with_known_policies(
        CastBCQDiscrete(spec_for(2), hidden=()),
        q_individual=[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],  # Q~ plays no part in pi(o)
        bc_logits=[[0.0, 0.0, 0.0], [0.0, 0.0, -10.0]],  # agent_1's action 2 fails its BCQ threshold
    )
    assert learner.config.partners == "joint"
    obs, joint_obs = learner.encoder.stacked(one_observation(2)), learner.encoder.joint(one_observation(2))
    q = torch.arange(9, dtype=torch.float32).view(1, 9) ** 2  # Q(a0, a1) = (3 * a0 + a1)^2

    def Q(a0, a1):
        return float((3 * a0 + a1) ** 2)

    greedy = learner.joint_policy(q, learner.candidates(obs, joint_obs))
    assert greedy.tolist() == [[2, 1]]  # (2, 2) has the largest value but a_1 = 2 is not a candidate
    actions = torch.tensor([[2], [0]])  # dataset: agent_0 took 2, agent_1 took 0; default 1
    teams = learner.partner_teams(obs, actions, joint_policy=greedy)
    assert teams[:, 0].tolist() == [[2, 1], [2, 0]]  # agent i keeps its own dataset action, the other plays pi(o)
    delta_0 = ((Q(2, 1) - Q(1, 1)) + (Q(2, 1) - Q(1, 1))) / 2  # pi_1(o) = 1 is the default already
    delta_1 = ((Q(2, 0) - Q(2, 1)) + (Q(1, 0) - Q(1, 1))) / 2  # pi_0(o) = 2, or masked to 1
    assert (delta_0, delta_1) == (33.0, -10.0)
    assert learner.counterfactual(q, teams)[:, 0].tolist() == pytest.approx([delta_0, delta_1])


def test_joint_partners_three_agents_by_hand():
    learner = with_known_policies(
        CastBCQDiscrete(spec_for(3, n_actions=2, default=0), hidden=()),
        q_individual=[[0.0, 0.0]] * 3,
        bc_logits=[[0.0, 0.0], [0.0, 0.0], [0.0, -10.0]],  # agent_2's candidates: {0}
    )
    obs, joint_obs = learner.encoder.stacked(one_observation(3)), learner.encoder.joint(one_observation(3))

    def Q(a0, a1, a2):
        return float(2 ** (4 * a0 + 2 * a1 + a2))

    q = torch.tensor([[Q(*a) for a in itertools.product(range(2), repeat=3)]])
    greedy = learner.joint_policy(q, learner.candidates(obs, joint_obs))
    assert greedy.tolist() == [[1, 1, 0]]
    actions = torch.tensor([[1], [1], [1]])
    teams = learner.partner_teams(obs, actions, joint_policy=greedy)
    assert teams[:, 0].tolist() == [[1, 1, 0], [1, 1, 0], [1, 1, 1]]
    # agent_0: partners (1, 0); subteams {}, {1}, {2}, {1, 2} give (1, 0), (0, 0), (1, 0), (0, 0)
    delta_0 = sum(Q(1, b, c) - Q(0, b, c) for b, c in [(1, 0), (0, 0), (1, 0), (0, 0)]) / 4
    delta_1 = sum(Q(a, 1, c) - Q(a, 0, c) for a, c in [(1, 0), (0, 0), (1, 0), (0, 0)]) / 4
    delta_2 = sum(Q(a, b, 1) - Q(a, b, 0) for a, b in [(1, 1), (0, 1), (1, 0), (0, 0)]) / 4
    assert (delta_0, delta_1, delta_2) == (37.5, 25.5, 21.25)
    assert learner.counterfactual(q, teams)[:, 0].tolist() == pytest.approx([delta_0, delta_1, delta_2])


def test_the_update_scores_against_the_joint_policy_of_the_critic_it_reads(spec, dataset):
    """Inside `update`, Eq. 8's partners are pi(o) of the current critic phi: the same targets as by the pieces above."""
    learner = learners.make("cast-bcq", spec, seed=0)
    batch = dataset.sample(16, np.random.default_rng(0)).to_torch()
    obs, joint_obs = learner.encoder.stacked(batch.observations), learner.encoder.joint(batch.observations)
    actions = torch.stack([batch.actions[a].long() for a in learner.agents])
    with torch.no_grad():
        q = learner.combined(learner.joint_values(learner.q_joint, joint_obs))
        greedy = learner.joint_policy(q, learner.candidates(obs, joint_obs))
        best = q.masked_fill(~learner.candidates(obs, joint_obs), float("-inf")).max(dim=1).values
        assert torch.equal(q.gather(1, learner.joint.index(greedy).unsqueeze(1)).squeeze(1), best)
        state = learner.generator.get_state()
        expected = learner.counterfactual(q, learner.partner_teams(obs, actions, joint_policy=greedy))
        learner.generator.set_state(state)
    captured = {}
    counterfactual = learner.counterfactual
    learner.counterfactual = lambda q_now, teams: captured.setdefault("target", counterfactual(q_now, teams))
    learner.update(batch)
    assert torch.allclose(captured["target"], expected)


def test_discrete_controls_are_the_behavior_mode_and_the_joint_critic(spec, dataset):
    learner, _ = trained_discrete(spec, dataset)
    rows = dataset.sample(5, np.random.default_rng(1))
    for row in range(5):
        observations = {a: rows.observations[a][row] for a in learner.agents}
        batch = {a: np.asarray(v)[None] for a, v in observations.items()}
        obs, joint_obs = learner.encoder.stacked(batch), learner.encoder.joint(batch)
        with torch.no_grad():
            mode = learner.bc(obs).argmax(dim=-1)[:, 0].tolist()
            q = learner.combined(learner.joint_values(learner.q_joint, joint_obs))[0]
        allowed = learner.candidates(obs, joint_obs)[0]
        best = max((j for j in range(learner.joint.size) if allowed[j]), key=lambda j: float(q[j]))
        controls = learner.controls()
        assert list(controls["vae_mode"].act(observations).values()) == mode
        assert list(controls["joint_greedy"].act(observations).values()) == learner.joint.table[best].tolist()


def trained_discrete(spec, dataset, updates=50, **config):
    learner = learners.make("cast-bcq", spec, seed=0, **config)
    rng = np.random.default_rng(0)
    for _ in range(updates):
        metrics = learner.update(dataset.sample(64, rng).to_torch())
    return learner, metrics


def test_controls_run_on_the_same_episodes_and_can_be_turned_off(spec, dataset, tmp_path):
    config = TrainConfig(steps=40, batch_size=32, eval_every=20, eval_episodes=2, final_eval_from=40, final_eval_episodes=3)
    history = learners.train(learners.make("cast-bcq", spec, seed=0), dataset, config, learner_name="cast-bcq", out_dir=tmp_path / "on")
    assert [row["eval_episodes"] for row in history] == [2, 3]
    assert "vae_mode_return_mean" not in history[0] and "joint_greedy_success_rate" in history[1]
    header = (tmp_path / "on" / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"vae_mode_return_mean", "joint_greedy_return_mean"} <= set(header)
    every = TrainConfig(steps=40, batch_size=32, eval_every=20, eval_episodes=2, controls="all")
    assert all("vae_mode_return_mean" in row for row in learners.train(learners.make("cast-bcq", spec), dataset, every, learner_name="x"))
    off = TrainConfig(steps=40, batch_size=32, eval_every=20, eval_episodes=2, controls="off")
    assert not any("vae_mode_return_mean" in row for row in learners.train(learners.make("cast-bcq", spec), dataset, off, learner_name="x"))


@pytest.mark.parametrize(
    "bad",
    [{"controls": "some"}, {"final_eval_from": 10}, {"eval_episodes": 1.5}, {"steps": 5.5}, {"eval_seed": -1}, {"seed": -1}],
)
def test_train_config_refuses_bad_evaluation_settings(bad):
    with pytest.raises(ValueError):
        TrainConfig(**bad)


def test_evaluation_settings_are_part_of_a_runs_identity(spec, dataset, tmp_path):
    config = TrainConfig(steps=20, batch_size=32, eval_every=10, eval_episodes=1)
    learners.train(learners.make("bc", spec), dataset, config, learner_name="bc", out_dir=tmp_path / "run")
    other = TrainConfig(steps=20, batch_size=32, eval_every=5, eval_episodes=2)
    with pytest.raises(RunMismatchError, match="eval_every"):
        learners.train(learners.make("bc", spec), dataset, other, learner_name="bc", out_dir=tmp_path / "run")


def test_a_folder_of_the_users_is_never_trained_into(spec, dataset, tmp_path):
    """Only a missing, empty or run folder is written to; the user's files, temporary ones included, stay as they were."""
    user = tmp_path / "userdir"
    user.mkdir()
    (user / "config.json").write_text('{"my": 1}')
    (user / ".notes.tmp").write_text("draft")
    config = TrainConfig(steps=5, batch_size=16, eval_every=5, eval_episodes=1)
    with pytest.raises(RunMismatchError, match="not a run folder"):
        learners.train(learners.make("bc", spec), dataset, config, learner_name="bc", out_dir=user)
    assert (user / "config.json").read_text() == '{"my": 1}' and (user / ".notes.tmp").read_text() == "draft"
    assert sorted(p.name for p in user.iterdir()) == [".notes.tmp", "config.json"]
    run = tmp_path / "run"
    learners.train(learners.make("bc", spec), dataset, config, learner_name="bc", out_dir=run)
    (run / ".notes.tmp").write_text("mine")  # a run folder's own temporaries are ours; a stranger's file is left alone
    learners.train(learners.make("bc", spec), dataset, TrainConfig(steps=10, batch_size=16, eval_every=5, eval_episodes=1),
                   learner_name="bc", out_dir=run)  # fmt: skip
    assert (run / ".notes.tmp").read_text() == "mine"
