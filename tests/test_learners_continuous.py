"""Continuous-action learners on small datasets of random-action multi-agent MuJoCo rollouts.

Hopper 3x1 has three agents with different observation sizes (8, 9, 8), so
padding, 2^(N-1) subteams and terminations are all exercised.
"""

import itertools
import json
import math

import numpy as np
import pettingzoo
import pytest
import torch
from gymnasium import spaces

import learners
import ma_offline_envs  # noqa: F401  (registers the environments)
from learners import LearnerSpec, TrainConfig
from learners.bcq_continuous import CentralizedBCQContinuous, IndependentBCQContinuous
from learners.cast_bcq_continuous import CastBCQContinuous
from learners.cast_bcq_discrete import CastBCQDiscrete
from learners.cli import resolve_run_settings
from learners.common import networks
from learners.common.icq import batch_softmax_weights
from learners.common.networks import StackedMLP, adam
from learners.common.precision import autocast, has_fast_bf16, resolve_bf16
from learners.icq_ma import ICQMA, advantage_weights
from learners.mabcq import MABCQ, mabcq_weights
from learners.mabcq_discrete import MABCQDiscrete
from ma_offline_envs import MultiAgentDataset
from ma_offline_envs.data.collect import rollout

HOPPER = "ma_offline_envs/Hopper-3x1-v0"
CONTINUOUS = ["cast-bcq", "bcq", "i-bcq", "mabcq", "icq-ma"]
DECENTRALIZED = ["cast-bcq", "i-bcq", "mabcq", "icq-ma"]
SMALL_BCQ = {"vae_hidden": (32, 32), "actor_hidden": (32, 32), "critic_hidden": (32, 32), "act_candidates": 16, "device": "cpu"}
SMALL = {name: dict(SMALL_BCQ) for name in ("cast-bcq", "bcq", "i-bcq", "mabcq")}
SMALL["icq-ma"] = {"actor_hidden": (32, 32), "critic_hidden": (32, 32), "mixer_hidden": (16,), "device": "cpu"}


def rollout_dataset(env_id: str, episodes: int, seed: int, max_cycles: int) -> MultiAgentDataset:
    """Uniformly random actions; the dataset records the env ID and default actions, as built datasets do."""
    env = pettingzoo.make("parallel", env_id, max_cycles=max_cycles)
    agents = list(env.possible_agents)

    def policy(_obs, rng):
        return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in agents}

    eps = [rollout(env, policy, seed + k, {a: "random" for a in agents}, k) for k in range(episodes)]
    lengths = [len(e) for e in eps]

    def cat(parts):
        return np.concatenate(parts)

    return MultiAgentDataset(
        dataset_id="test/random-v0",
        agents=agents,
        observation_spaces={a: env.observation_space(a) for a in agents},
        action_spaces={a: env.action_space(a) for a in agents},
        state_space=env.state_space,
        observations={a: cat([e.observations[a][:-1] for e in eps]) for a in agents},
        actions={a: cat([e.actions[a] for e in eps]).astype(np.float32) for a in agents},
        rewards=cat([e.rewards for e in eps]).astype(np.float32),
        next_observations={a: cat([e.observations[a][1:] for e in eps]) for a in agents},
        terminations=cat([e.terminations for e in eps]),
        truncations=cat([e.truncations for e in eps]),
        states=cat([e.states[:-1] for e in eps]),
        next_states=cat([e.states[1:] for e in eps]),
        episode_starts=np.concatenate([[0], np.cumsum(lengths)]),
        episode_seeds=[e.seed for e in eps],
        episode_behavior={a: ["random"] * episodes for a in agents},
        metadata={"ma_offline_envs": {"pettingzoo_env_id": env_id, "default_actions": {a: env.default_action(a).tolist() for a in agents}}},
    )


@pytest.fixture(scope="module")
def hopper():
    return rollout_dataset(HOPPER, episodes=30, seed=0, max_cycles=60)


@pytest.fixture(scope="module")
def spec(hopper):
    return LearnerSpec.from_dataset(hopper)


def observations(dataset, row):
    return {a: dataset.observations[a][row] for a in dataset.agents}


def trained(name, spec, dataset, updates, seed=0, **extra):
    learner = learners.make(name, spec, seed=seed, **SMALL[name], **extra)
    rng = np.random.default_rng(seed)
    for _ in range(updates):
        metrics = learner.update(dataset.sample(64, rng).to_torch())
    return learner, metrics


def test_the_dataset_has_terminations_and_time_limits(hopper):
    assert hopper.terminations.any() and hopper.truncations.any()


@pytest.mark.parametrize(
    ("name", "cls"),
    [
        ("cast-bcq", CastBCQContinuous),
        ("bcq", CentralizedBCQContinuous),
        ("i-bcq", IndependentBCQContinuous),
        ("mabcq", MABCQ),
        ("icq-ma", ICQMA),
    ],
)
def test_registry_picks_the_continuous_class_from_box_actions(name, cls, spec):
    assert type(learners.make(name, spec, **SMALL[name])) is cls


def test_registry_keeps_discrete_classes_and_refuses_mismatched_spaces(spec):
    grid = discrete_spec(2)
    assert type(learners.make("cast-bcq", grid)) is CastBCQDiscrete
    with pytest.raises(TypeError, match="built for Discrete actions"):
        learners.make("i-icq", spec)
    assert type(learners.make("mabcq", grid)) is MABCQDiscrete
    with pytest.raises(TypeError, match="built for Box actions"):
        learners.make("iql", grid)
    with pytest.raises(TypeError, match="presets are for the continuous"):
        learners.make("cast-bcq", grid, preset="cpu")


@pytest.mark.parametrize("name", CONTINUOUS)
def test_trains_a_few_hundred_updates_without_nan(name, spec, hopper):
    learner, metrics = trained(name, spec, hopper, updates=200)
    assert isinstance(learner, learners.Learner)
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    assert all(v.dim() == 0 and not v.requires_grad for v in metrics.values())  # no host syncs inside update
    for row in (0, 17, 101):
        action = learner.act(observations(hopper, row))
        assert all(spec.action_spaces[a].contains(v) for a, v in action.items()), action


def test_bf16_and_fp32_updates_agree_closely(spec, hopper):
    batch = hopper.sample(64, np.random.default_rng(3)).to_torch()
    fp32 = learners.make("cast-bcq", spec, seed=3, bf16=False, **SMALL["cast-bcq"]).update(batch)
    bf16 = learners.make("cast-bcq", spec, seed=3, bf16=True, **SMALL["cast-bcq"]).update(batch)
    for key in ("vae_loss", "joint_q_loss"):
        assert float(bf16[key]) == pytest.approx(float(fp32[key]), rel=0.05)


@pytest.mark.parametrize("name", DECENTRALIZED)
def test_decentralized_learners_act_on_their_own_observation(name, spec, hopper):
    learner, _ = trained(name, spec, hopper, updates=100, seed=1)
    assert learner.decentralized
    rng = np.random.default_rng(0)
    for row in rng.integers(0, len(hopper), size=4):
        mine = observations(hopper, row)
        for other_row in rng.integers(0, len(hopper), size=3):
            other = observations(hopper, other_row)
            for agent in hopper.agents:
                mixed = {a: (mine[a] if a == agent else other[a]) for a in hopper.agents}
                assert np.array_equal(learner.act(mine)[agent], learner.act(mixed)[agent])


def test_centralized_bcq_says_it_is_not_decentralized(spec):
    assert not learners.make("bcq", spec, **SMALL["bcq"]).decentralized


@pytest.mark.parametrize("name", CONTINUOUS)
def test_save_and_load_give_identical_actions(name, spec, hopper, tmp_path):
    learner, _ = trained(name, spec, hopper, updates=50, seed=2)
    learner.save(tmp_path / "ckpt.pt")
    fresh = learners.make(name, spec, seed=99, **SMALL[name])
    rows = [observations(hopper, row) for row in (0, 5, 50)]

    def acts(model):
        return [model.act(obs) for obs in rows]

    def same(a, b):
        return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in x)

    assert not same(acts(fresh), acts(learner))
    fresh.load(tmp_path / "ckpt.pt")
    assert same(acts(fresh), acts(learner))
    batch = hopper.sample(64, np.random.default_rng(5)).to_torch()
    a, b = learner.update(batch), fresh.update(batch)  # loaded learners keep training identically
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_checkpoint_from_another_device_type_loads_with_a_warning(spec, hopper):
    learner, _ = trained("i-bcq", spec, hopper, updates=5)
    state = learner.state_dict()
    state["generator"] = torch.zeros(16, dtype=torch.uint8)  # the size of a CUDA generator's state
    fresh = learners.make("i-bcq", spec, seed=5, **SMALL["i-bcq"])
    with pytest.warns(UserWarning, match="another device type"):
        fresh.load_state_dict(state)
    obs = observations(hopper, 3)
    assert all(np.array_equal(fresh.act(obs)[a], learner.act(obs)[a]) for a in hopper.agents)


# --- Eq. 8 by hand -----------------------------------------------------------------
def box_spec(action_dims: list[int], obs_dim: int = 2) -> LearnerSpec:
    agents = [f"agent_{i}" for i in range(len(action_dims))]
    return LearnerSpec(
        agents=agents,
        observation_spaces={a: spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32) for a in agents},
        action_spaces={a: spaces.Box(-5, 5, (d,), np.float32) for a, d in zip(agents, action_dims, strict=True)},
        state_space=spaces.Box(-np.inf, np.inf, (3,), np.float32),
        default_actions={a: np.zeros(d, np.float32) for a, d in zip(agents, action_dims, strict=True)},
    )


def discrete_spec(n_agents: int) -> LearnerSpec:
    agents = [f"agent_{i}" for i in range(n_agents)]
    return LearnerSpec(
        agents=agents,
        observation_spaces={a: spaces.MultiDiscrete([2, 2]) for a in agents},
        action_spaces={a: spaces.Discrete(3) for a in agents},
        state_space=spaces.MultiDiscrete([2, 2]),
        default_actions={a: np.array(1) for a in agents},
    )


def cast(action_dims, **config):
    return CastBCQContinuous(box_spec(action_dims), **SMALL["cast-bcq"], **config)


def test_counterfactual_target_two_agents_by_hand():
    """N = 2, agent_0 acts in 2 dims and agent_1 in 1: joint action (x1, x2, y); subteams {} and {other}."""
    learner = cast([2, 1])

    def q(joint_obs, joint_action):  # Q(o, (x1, x2, y)) = o_0 * (x1 + x2 + y) + x1 * y + x1^2
        x1, x2, y = joint_action.unbind(-1)
        return joint_obs[:, 0] * (x1 + x2 + y) + x1 * y + x1**2

    joint_obs = torch.tensor([[0.0, 0.0, 0.0, 0.0], [1.0, 7.0, 7.0, 7.0]])  # two rows: o_0 = 0 and o_0 = 1
    actions = torch.tensor([[[1.0, 2.0], [1.0, 2.0]], [[3.0, 0.0], [3.0, 0.0]]])  # (N, B, W): x = (1, 2), y = 3
    got = learner.counterfactual(q, joint_obs, actions)
    # row 0: Q(x, y) = x1 y + x1^2 = 4, Q(0, y) = 0, Q(x, 0) = 1, Q(0, 0) = 0
    # Delta_0 = ((4 - 0) + (1 - 0)) / 2 = 2.5;  Delta_1 = ((4 - 1) + (0 - 0)) / 2 = 1.5
    # row 1 adds o_0 * (sum of the non-default parts): Q(x, y) = 10, Q(0, y) = 3, Q(x, 0) = 4, Q(0, 0) = 0
    # Delta_0 = ((10 - 3) + (4 - 0)) / 2 = 5.5;  Delta_1 = ((10 - 4) + (3 - 0)) / 2 = 4.5
    assert got.tolist() == [[2.5, 5.5], [1.5, 4.5]]


def test_counterfactual_target_three_agents_by_hand():
    """N = 3: the 4 subteams of the two others are enumerated (4 <= M = 6)."""
    learner = cast([1, 1, 1])
    assert learner.enumerated is not None

    def q(joint_obs, joint_action):  # Q(a, b, c) = a b c + a + 2 b + 3 c + a b
        a, b, c = joint_action.unbind(-1)
        return a * b * c + a + 2 * b + 3 * c + a * b

    actions = torch.tensor([1.0, 2.0, 3.0]).view(3, 1, 1)
    got = learner.counterfactual(q, torch.zeros(1, 6), actions)[:, 0]
    # agent_0: Q(1, b, c) - Q(0, b, c) = b c + 1 + b over (b, c) in (2, 3), (0, 3), (2, 0), (0, 0): 9, 1, 3, 1
    # agent_1: Q(a, 2, c) - Q(a, 0, c) = 2 a c + 4 + 2 a over (a, c) in (1, 3), (0, 3), (1, 0), (0, 0): 12, 4, 6, 4
    # agent_2: Q(a, b, 3) - Q(a, b, 0) = 3 a b + 9 over (a, b) in (1, 2), (0, 2), (1, 0), (0, 0): 15, 9, 9, 9
    assert got.tolist() == [14 / 4, 26 / 4, 42 / 4]
    with autocast(torch.device("cpu"), enabled=True):  # as inside a bf16 update: differences of large values stay exact
        big = learner.counterfactual(lambda o, a: 1000.0 + q(o, a), torch.zeros(1, 6), actions)[:, 0]
    assert big.dtype == torch.float32 and big.tolist() == [14 / 4, 26 / 4, 42 / 4]


def test_counterfactual_without_subteams_uses_only_the_empty_one():
    learner = cast([1, 1, 1], subteams=False)

    def q(joint_obs, joint_action):
        a, b, c = joint_action.unbind(-1)
        return a * b * c + a + 2 * b + 3 * c + a * b

    got = learner.counterfactual(q, torch.zeros(1, 6), torch.tensor([1.0, 2.0, 3.0]).view(3, 1, 1))[:, 0]
    assert got.tolist() == [9.0, 12.0, 15.0]  # the (2, 3), (1, 3), (1, 2) terms above


def test_sampled_subteams_for_many_agents_average_to_the_enumeration():
    enumerated = cast([1, 1, 1, 1], subteam_samples=6)  # 4 * 8 + 15 = 47 joint values <= 2 N M = 48: listed
    sampled = cast([1, 1, 1, 1], subteam_samples=2)  # 47 > 16: M = 2 drawn per agent and row
    assert enumerated.enumerated is not None and sampled.enumerated is None
    weights = torch.randn(16, generator=torch.Generator().manual_seed(0))

    def q(joint_obs, joint_action):  # an arbitrary function of which agents act (actions are 0 or 1)
        index = (joint_action * torch.tensor([8.0, 4.0, 2.0, 1.0])).sum(-1).long()
        return weights[index]

    actions = torch.ones(4, 4000, 1)
    exact = enumerated.counterfactual(q, torch.zeros(1, 8), actions[:, :1])[:, 0]
    estimate = sampled.counterfactual(q, torch.zeros(4000, 8), actions).mean(dim=1)
    assert torch.allclose(estimate, exact, atol=0.1)


def test_enumeration_wherever_it_needs_no_more_joint_values_than_sampling():
    """Data partners: 2^N values against 2 N M; policy partners: N 2^(N-1) + 2^N - 1 against 2 N M."""
    assert cast([1] * 4, partners="data", subteam_samples=2).enumerated[0].shape[0] == 16  # 16 <= 16
    assert cast([1] * 4, partners="data", subteam_samples=1).enumerated is None  # 16 > 8
    assert cast([1] * 5, partners="data", subteam_samples=4).enumerated[0].shape[0] == 32  # 32 <= 40 (sampled before: 16 > 4)
    assert cast([1, 1, 1], subteam_samples=6).enumerated[0].shape[0] == 3 * 4 + 7
    assert cast([1, 1, 1], subteams=False).enumerated[0].shape[0] == 3 + 3  # (a_i, pi_-i) and (a^d_i, pi_-i) per agent


def eq8_by_definition(q, actions, partners, default=0.0):
    """Delta_i = mean over subteams S of the others of Q(a_i, p^S_-i) - Q(a^d_i, p^S_-i), by loops, one row."""
    n, deltas = len(actions), []
    for i in range(n):
        others = [j for j in range(n) if j != i]
        terms = []
        for r in range(len(others) + 1):
            for subteam in itertools.combinations(others, r):
                team = [default if j in subteam else partners[j] for j in range(n)]
                terms.append(q([*team[:i], actions[i], *team[i + 1 :]]) - q([*team[:i], default, *team[i + 1 :]]))
        deltas.append(sum(terms) / len(terms))
    return deltas


@pytest.mark.parametrize("partners", ["data", "policy"])
def test_exact_enumeration_is_eq8s_expectation_for_four_agents(partners):
    """N = 4, M = 2: 2 N M = 16 >= the exact count, so the update lists the 8 subteams of every agent's 3 others."""
    learner = cast([1, 1, 1, 1], partners=partners, subteam_samples=2 if partners == "data" else 6)
    assert learner.enumerated is not None
    weights = torch.arange(1.0, 5.0)

    def q(joint_obs, joint_action):  # products make every subteam matter
        return (joint_action * weights).sum(-1) + joint_action.prod(-1) + joint_action[..., 0] * joint_action[..., 2] ** 2

    data, policy = [1.0, 2.0, -1.0, 3.0], [0.5, -2.0, 2.0, 1.5]
    others = data if partners == "data" else policy
    expected = eq8_by_definition(lambda a: float(q(None, torch.tensor(a))), data, others)
    actions = torch.tensor(data).view(4, 1, 1)
    got = learner.counterfactual(q, torch.zeros(1, 8), actions, None if partners == "data" else torch.tensor(policy).view(4, 1, 1))
    assert torch.allclose(got[:, 0], torch.tensor(expected), atol=1e-5)


def test_sampled_subteams_with_policy_partners_average_to_the_enumeration():
    enumerated, sampled = cast([1, 1, 1, 1], subteam_samples=6), cast([1, 1, 1, 1], subteam_samples=2)
    assert enumerated.enumerated is not None and sampled.enumerated is None

    def q(joint_obs, joint_action):
        return (joint_action * torch.arange(1.0, 5.0)).sum(-1) + joint_action.prod(-1)

    rows = 100_000
    actions = torch.tensor([1.0, 2.0, -1.0, 3.0]).view(4, 1, 1).expand(4, rows, 1)
    partners = torch.tensor([0.5, -2.0, 2.0, 1.5]).view(4, 1, 1).expand(4, rows, 1)
    exact = enumerated.counterfactual(q, torch.zeros(1, 8), actions[:, :1], partners[:, :1])[:, 0]
    estimate = sampled.counterfactual(q, torch.zeros(rows, 8), actions, partners).mean(dim=1)
    assert torch.allclose(estimate, exact, atol=0.15)  # per-row terms within +-12: the mean's std is below 0.04


def test_policy_partners_two_agents_by_hand():
    """N = 2, partners' actions p from their policies, agent i's own action from the data: Q(x, y) = x y + x + 2 y."""
    learner = cast([1, 1], partners="policy")

    def q(joint_obs, joint_action):
        x, y = joint_action.unbind(-1)
        return x * y + x + 2 * y

    actions, partners = torch.tensor([3.0, 5.0]).view(2, 1, 1), torch.tensor([1.0, -1.0]).view(2, 1, 1)
    got = learner.counterfactual(q, torch.zeros(1, 4), actions, partners)[:, 0]
    # agent_0 (x = 3) with partner y = -1 or default 0: ((Q(3, -1) - Q(0, -1)) + (Q(3, 0) - Q(0, 0))) / 2 = ((-2 + 2) + 3) / 2
    # agent_1 (y = 5) with partner x = 1 or 0: ((Q(1, 5) - Q(1, 0)) + (Q(0, 5) - Q(0, 0))) / 2 = ((16 - 1) + 10) / 2
    assert got.tolist() == [1.5, 12.5]


def test_policy_partners_act_as_the_execution_rule(spec, hopper):
    """The partners' actions of Eq. 8 are `act`'s: the best of perturbed VAE samples under Q~^1_j, on o_j alone."""
    learner, _ = trained("cast-bcq", spec, hopper, updates=30, partners="policy")
    n, k = len(hopper.agents), learner.config.act_candidates
    rows = [observations(hopper, row) for row in (0, 7)]
    obs = torch.stack([learner.encoder.stacked({a: r[a][None] for a in hopper.agents})[:, 0] for r in rows], dim=1)  # (N, 2, W_o)
    obs_rows = obs.repeat_interleave(k, dim=1)
    with torch.no_grad(), autocast(learner.device, learner.bf16):  # as inside the update
        proposals = learner.vae.decode(obs_rows, learner.vae.execution_latents.repeat(1, 2, 1)).view(n, 2, k, -1)
        got = learner._policy_actions(obs_rows, proposals)
    for b, row in enumerate(rows):
        acted = learner.act(row)
        for i, agent in enumerate(hopper.agents):
            width = len(acted[agent])
            assert np.allclose(got[i, b, :width].numpy(), acted[agent], atol=1e-6)


def test_partners_and_latent_clip_presets(spec, hopper):
    paper = learners.make("cast-bcq", spec, device="cpu")
    assert paper.config.partners == "joint" and paper.config.latent_clip == 0.05  # the paper's reading; the release's code value
    for partners in ("joint", "policy", "data"):
        _, metrics = trained("cast-bcq", spec, hopper, updates=20, partners=partners)
        assert all(np.isfinite(float(v)) for v in metrics.values())
    with pytest.raises(ValueError, match="partners must be"):
        learners.make("cast-bcq", spec, partners="dataset", device="cpu")


def test_padded_hidden_units_stay_zero_and_change_nothing():
    """StackedMLP(pad_to=32): 40 -> 64 and 33 -> 64 wide, the same function and gradients as without padding."""
    torch.manual_seed(0)
    padded = StackedMLP(2, 5, (40, 33), 3, torch.Generator().manual_seed(1), pad_to=32)
    plain = StackedMLP(2, 5, (40, 33), 3, torch.Generator().manual_seed(1))
    assert [tuple(w.shape) for w in padded.weights] == [(2, 5, 64), (2, 64, 64), (2, 64, 3)]
    optimizer = adam(list(padded.parameters()), 1e-2)
    for _ in range(5):
        x = torch.randn(2, 16, 5)
        optimizer.zero_grad()
        padded(x).square().sum().backward()
        optimizer.step()
    assert padded.weights[0][:, :, 40:].abs().sum() == 0 and padded.biases[0][:, :, 40:].abs().sum() == 0
    assert padded.weights[1][:, 40:].abs().sum() == 0 and padded.weights[1][:, :, 33:].abs().sum() == 0
    assert padded.weights[2][:, 33:].abs().sum() == 0
    with torch.no_grad():
        for layer, (w, b) in enumerate(zip(plain.weights, plain.biases, strict=True)):
            w.copy_(padded.weights[layer][:, : w.shape[1], : w.shape[2]])
            b.copy_(padded.biases[layer][:, :, : b.shape[2]])
    x = torch.randn(2, 16, 5)
    assert torch.allclose(padded(x), plain(x), atol=1e-6)


def test_forced_bf16_runs_on_every_cpu():
    """bf16 autocast forced on a CPU without native bf16 (AVX2 only) takes the batched path instead of oneDNN's fused one."""
    net = StackedMLP(2, 7, (40, 33), 2, torch.Generator().manual_seed(0), fp32_output=True, pad_to=32)
    x = torch.randn(2, networks.FUSED_MIN_ROWS, 7, requires_grad=True)
    with autocast(torch.device("cpu"), enabled=True):
        y = net(x)
    y.square().sum().backward()
    assert torch.isfinite(y).all() and torch.isfinite(x.grad).all()
    assert networks._fused_bf16(torch.zeros(1)) is False  # outside autocast


@pytest.mark.skipif(not has_fast_bf16(torch.device("cpu")), reason="this CPU has no native bf16: the fused oneDNN path is not taken")
def test_fused_bf16_layers_match_batched_matmuls(monkeypatch):
    """Under bf16 autocast on CPU the fused oneDNN path gives the batched-matmul path's outputs and gradients."""
    net = StackedMLP(3, 7, (40, 33), 2, torch.Generator().manual_seed(0), fp32_output=True, pad_to=32)
    x = torch.randn(3, 50, 7, requires_grad=True)

    def run():
        with autocast(torch.device("cpu"), enabled=True):
            y = net(x)
        net.zero_grad()
        x.grad = None
        y.square().sum().backward()
        return [y.detach(), x.grad, *(p.grad for p in net.parameters())]

    monkeypatch.setattr(networks, "FUSED_MIN_ROWS", 0)  # 50 rows
    calls, apply = [], networks._FusedLinear.apply
    monkeypatch.setattr(networks._FusedLinear, "apply", lambda *args: calls.append(1) or apply(*args))
    fused = run()
    assert len(calls) == 3 * 2  # members x hidden layers; the fp32 last layer is a float32 matmul
    monkeypatch.setattr(networks, "_fused_bf16", lambda _: False)
    batched = run()
    assert all(torch.allclose(a, b, rtol=1e-2, atol=1e-3) for a, b in zip(fused, batched, strict=True))


def test_ablation_flags_change_the_networks_and_targets(spec, hopper):
    assert learners.make("cast-bcq", spec, **SMALL["cast-bcq"]).q_joint.members == 2
    assert learners.make("cast-bcq", spec, clipped_double_q=False, **SMALL["cast-bcq"]).q_joint.members == 1
    for flags in ({"csaa": False}, {"advantage_weighting": True}):
        _, metrics = trained("cast-bcq", spec, hopper, updates=20, **flags)
        assert all(np.isfinite(float(v)) for v in metrics.values())


# --- MABCQ and ICQ-MA weights by hand ----------------------------------------------
def test_mabcq_weights_by_hand():
    next_value = torch.tensor([[2.0, 4.0, -1.0, 3.0]])
    expected = torch.tensor([[1.0, 4.0, 2.0, 1.0]])
    log_p = torch.tensor([[0.0, math.log(2), 0.0, math.log(2)]])
    not_done = torch.tensor([[1.0, 1.0, 1.0, 0.0]])

    # lambda_v = V / Vbar where defined: 2, 1, (V < 0) 1, (terminal) 1
    # lambda_n = exp(max log p - log p) = 2, 1, 2, 1;  products 4, 1, 2, 1, mean 2
    def close(got, expected):
        return torch.allclose(got, torch.tensor(expected))

    assert close(mabcq_weights(next_value, expected, log_p, not_done), [[2.0, 0.5, 1.0, 0.5]])
    assert close(mabcq_weights(next_value, expected, log_p, not_done, clip=1.5), [[1.5, 0.5, 1.0, 0.5]])
    only_v = mabcq_weights(next_value, expected, log_p, not_done, transition_normalization=False)
    assert close(only_v, [[2 / 1.25, 1 / 1.25, 1 / 1.25, 1 / 1.25]])  # products 2, 1, 1, 1, mean 1.25
    none = mabcq_weights(next_value, expected, log_p, not_done, value_deviation=False, transition_normalization=False)
    assert close(none, [[1.0, 1.0, 1.0, 1.0]])
    sure = mabcq_weights(next_value, expected, torch.tensor([[0.0, -500.0, 0.0, 0.0]]), not_done)  # 1 / p overflows float32
    assert close(sure, [[0.0, 4.0, 0.0, 0.0]])  # all the weight on the least likely next state, finite


def test_mabcq_transition_density_by_hand(spec, hopper):
    """With a zeroed output layer the model is N(o, I): log p = sum over real dims of -(o' - o)^2 / 2 - log(2 pi) / 2."""
    learner = learners.make("mabcq", spec, **SMALL["mabcq"])
    with torch.no_grad():
        learner.transition.weights[-1].zero_()
        learner.transition.biases[-1].zero_()
    batch = hopper.sample(8, np.random.default_rng(0)).to_torch()
    obs, next_obs = learner.encoder.stacked(batch.observations), learner.encoder.stacked(batch.next_observations)
    got = learner.log_density(obs, learner.actions.stacked(batch.actions), next_obs)
    for i, agent in enumerate(hopper.agents):  # agent_0 and agent_2 see 8 numbers, padded to 9
        diff = batch.next_observations[agent] - batch.observations[agent]
        expected = (-0.5 * diff**2 - 0.5 * math.log(2 * math.pi)).sum(-1)
        assert torch.allclose(got[i], expected, atol=1e-5)


def test_icq_weights_by_hand():
    w = batch_softmax_weights(torch.tensor([0.0, math.log(3), 5.0]), torch.tensor([True, True, False]))
    assert torch.allclose(w, torch.tensor([0.5, 1.5, 0.0]))  # softmax (1/4, 3/4) over the 2 valid rows, times 2
    # A_i = w_i(s) (Q_i - baseline): (0.5 * 2, 0.5 * 4) = (1, 2); alpha = 1: 2 * softmax(1, 2)
    got = advantage_weights(torch.tensor([[2.0, 4.0]]), torch.tensor([[0.0, 0.0]]), torch.tensor([[0.5, 0.5]]), alpha=1.0)
    e = math.exp(1.0)
    assert torch.allclose(got, torch.tensor([[2 / (1 + e), 2 * e / (1 + e)]]))


def test_icq_ma_mixing_weights_are_non_negative_and_sum_to_one(spec, hopper):
    learner, _ = trained("icq-ma", spec, hopper, updates=50)
    states = torch.as_tensor(hopper.states[:500], dtype=torch.float32) * 10  # far outside the data as well
    w, bias = learner.mixing(states)
    assert w.shape == (3, 500) and bias.shape == (500,)
    assert (w >= 0).all() and torch.allclose(w.sum(dim=0), torch.ones(500))


def test_icq_ma_logs_its_largest_critic_weight(spec, hopper):
    """omega above 1 / gamma makes the largest targets feed on themselves: the metric that shows beta against the Q scale."""
    smac = {"beta": 1000.0, "alpha": 0.1, "critic_weight_scale": 1.0, "critic_weight_clip": None}  # the SMAC release's
    _, metrics = trained("icq-ma", spec, hopper, updates=3, **smac)
    assert 1.0 <= float(metrics["critic_weight_max"]) < 1.1  # beta 1000 against a young critic's small values: near 1
    _, sharp = trained("icq-ma", spec, hopper, updates=3, **{**smac, "beta": 1e-6})
    assert float(sharp["critic_weight_max"]) > 10  # nearly all of the batch's weight on one row


def test_icq_ma_scales_and_clips_its_critic_weights_as_icqs_mujoco_code(spec, hopper):
    """omega = min(scale * batch-softmax, clip): at most 1 keeps gamma * omega below 1, so no target feeds on itself."""
    config = learners.make("icq-ma", spec, device="cpu").config  # the defaults are ICQ's MuJoCo code's
    assert (config.beta, config.alpha, config.critic_weight_scale, config.critic_weight_clip) == (600.0, 600.0, 0.5, 1.0)
    _, sharp = trained("icq-ma", spec, hopper, updates=3, beta=1e-6)
    assert float(sharp["critic_weight_max"]) == 1.0  # the row that held nearly all the weight (0.5 x 256), cut to 1
    _, flat = trained("icq-ma", spec, hopper, updates=3, beta=1e12)
    assert float(flat["critic_weight_max"]) == pytest.approx(0.5)  # every omega 1 before the scale
    _, unclipped = trained("icq-ma", spec, hopper, updates=3, beta=1e-6, critic_weight_scale=1.0, critic_weight_clip=None)
    assert float(unclipped["critic_weight_max"]) > 10
    with pytest.raises(ValueError, match="critic_weight_clip"):
        learners.make("icq-ma", spec, critic_weight_clip=0.0)


# --- presets, configs, precision --------------------------------------------------
def test_presets_and_overrides(spec):
    paper = learners.make("cast-bcq", spec, device="cpu")
    cpu = learners.make("cast-bcq", spec, preset="cpu", device="cpu", critic_hidden=[64, 64])
    assert paper.config.vae_hidden == (750, 750) and paper.config.lam == 0.9 and paper.config.phi == 0.001
    assert cpu.config.vae_hidden == (256, 256) and cpu.config.critic_hidden == (64, 64)  # JSON lists become tuples
    assert learners.make("bcq", spec, device="cpu").config.lam == 0.75
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        learners.make("i-bcq", spec, preset="fast")
    with pytest.raises(TypeError, match="unknown hyperparameters \\['vae_hidden'\\]"):
        learners.make("icq-ma", spec, vae_hidden=(8,))
    with pytest.raises(ValueError, match="lam must be in"):
        learners.make("cast-bcq", spec, lam=2.0)


def test_run_settings_from_preset_file_and_flags(tmp_path):
    file = tmp_path / "run.json"
    file.write_text(json.dumps({"preset": "cpu", "train": {"steps": 50, "seed": 7}, "hyperparameters": {"lam": 0.5}, "learner": "x"}))
    got = resolve_run_settings(None, file, '{"phi": 0.01}', {"eval_every": 10})
    assert got == {
        "preset": "cpu",
        "train": {"batch_size": 256, "steps": 50, "eval_every": 10},
        "hyperparameters": {"lam": 0.5, "phi": 0.01},
    }
    assert resolve_run_settings("paper", file, None, {})["train"]["batch_size"] == 1024
    file.write_text(json.dumps({"bogus": 1}))
    with pytest.raises(ValueError, match="unknown keys \\['bogus'\\]"):
        resolve_run_settings(None, file, None, {})


def test_a_run_records_the_learner_full_config(spec, hopper, tmp_path):
    learner = learners.make("cast-bcq", spec, seed=0, **SMALL["cast-bcq"])
    config = TrainConfig(steps=20, batch_size=32, eval_every=20, eval_episodes=1)
    history = learners.train(learner, hopper, config, learner_name="cast-bcq", out_dir=tmp_path, run_config={"preset": None})
    assert history[-1]["step"] == 20 and np.isfinite(history[-1]["return_mean"])
    record = json.loads((tmp_path / "config.json").read_text())["learner_config"]
    assert record["vae_hidden"] == [32, 32] and record["subteam_samples"] == 6 and record["lam"] == 0.9
    assert record["resolved_device"] == "cpu" and record["resolved_bf16"] == has_fast_bf16(torch.device("cpu"))


def test_bf16_is_on_by_default_only_with_fast_bf16():
    cpu = torch.device("cpu")
    flags = open("/proc/cpuinfo").read()
    assert has_fast_bf16(cpu) == ("amx_bf16" in flags or "avx512_bf16" in flags)
    assert resolve_bf16(None, cpu) == has_fast_bf16(cpu)
    assert resolve_bf16(False, cpu) is False and resolve_bf16(True, cpu) is True


def test_every_agent_network_is_one_stacked_module(spec):
    learner = learners.make("cast-bcq", spec, **SMALL["cast-bcq"])
    n = len(spec.agents)
    assert learner.vae.encoder.members == n and learner.perturb.net.members == n and learner.q_individual.members == 2 * n
    assert learner.q_joint.members == 2  # one shared pair of joint critics, not one per agent
    assert list(itertools.chain.from_iterable(p.shape[:1] for p in learner.vae.decoder.weights)) == [n, n, n]


# --- Eq. 8 with the paper's partners (the joint policy pi(o)), the controls, the release's state input ---------------------


def test_joint_partners_two_agents_by_hand():
    """pi(o) is the joint critic's best candidate joint action; Q(x, y) = x y + x + 2 y, candidates (1, 1), (-1, 3), (2, -2)."""
    learner = cast([1, 1])
    assert learner.config.partners == "joint"

    def q(joint_obs, joint_action):
        x, y = joint_action.unbind(-1)
        return x * y + x + 2 * y

    options = torch.tensor([[1.0, -1.0, 2.0], [1.0, 3.0, -2.0]]).view(2, 3, 1)  # (N, B kp, W): one row, kp = 3
    greedy = learner._joint_greedy(q, torch.zeros(3, 4), options, 3)  # values 4, 2, -6
    assert greedy.view(2).tolist() == [1.0, 1.0]
    got = learner.counterfactual(q, torch.zeros(1, 4), torch.tensor([3.0, 5.0]).view(2, 1, 1), greedy)[:, 0]
    # agent_0 (x = 3), partner y = pi_1(o) = 1 or default 0: ((Q(3, 1) - Q(0, 1)) + (Q(3, 0) - Q(0, 0))) / 2 = (6 + 3) / 2
    # agent_1 (y = 5), partner x = pi_0(o) = 1 or 0: ((Q(1, 5) - Q(1, 0)) + (Q(0, 5) - Q(0, 0))) / 2 = (15 + 10) / 2
    assert got.tolist() == [4.5, 12.5]


def test_joint_partners_three_agents_against_the_definition():
    learner = cast([1, 2, 1])
    weights = torch.arange(1.0, 5.0)

    def q(joint_obs, joint_action):
        return (joint_action * weights).sum(-1) + joint_action.prod(-1) + joint_action[..., 0] * joint_action[..., 3] ** 2

    # two rows, four candidate joint actions each: (N, B kp, W), agent_1 has two action dims (agent_0 and agent_2 pad theirs)
    generator = torch.Generator().manual_seed(0)
    options = torch.randn(3, 2 * 4, 2, generator=generator)
    options[[0, 2], :, 1] = 0.0
    greedy = learner._joint_greedy(q, torch.zeros(2 * 4, 6), options, 4)
    joint = learner.actions.joint(options.transpose(0, 1)).view(2, 4, 4)  # (B, kp, sum of dims)
    for row in range(2):
        values = [float(q(None, joint[row, c])) for c in range(4)]
        assert torch.equal(greedy[:, row], options[:, row * 4 + int(np.argmax(values))])
    actions = torch.tensor([[0.5, 0.0], [1.0, -1.0], [2.0, 0.0]]).view(3, 1, 2)
    partners = greedy[:, :1]
    flat = [float(v) for v in learner.actions.joint(partners.transpose(0, 1))[0]]
    data = [float(v) for v in learner.actions.joint(actions.transpose(0, 1))[0]]

    def by_agent(values):  # joint vector -> per-agent parts, for the definition's loops
        return [values[0:1], values[1:3], values[3:4]]

    def q_parts(parts):  # None: the agent at its default action, zeros of its width
        widths = [1, 2, 1]
        return float(q(None, torch.tensor([v for part, w in zip(parts, widths, strict=True) for v in (part or [0.0] * w)])))

    expected = eq8_by_definition(q_parts, by_agent(data), by_agent(flat), default=None)
    got = learner.counterfactual(q, torch.zeros(1, 6), actions, partners)[:, 0]
    assert torch.allclose(got, torch.tensor(expected), atol=1e-5)


def test_continuous_controls_decode_at_zero_and_let_the_joint_critic_choose(spec, hopper):
    learner, _ = trained("cast-bcq", spec, hopper, updates=20)
    row = observations(hopper, 3)
    obs = learner.encoder.stacked({a: row[a][None] for a in hopper.agents})
    with torch.no_grad(), autocast(learner.device, learner.bf16):
        mode = learner.vae.decode(obs, torch.zeros(len(hopper.agents), 1, learner.latent_dim))[:, 0]
        k = learner.config.act_candidates
        rows = obs.expand(-1, k, -1)
        candidates = learner.perturb(rows, learner.vae.decode(rows, learner.vae.execution_latents))  # (N, k, W)
        joint_obs = learner.encoder.joint({a: row[a][None] for a in hopper.agents}).expand(k, -1)
        values = learner._joint_value(learner.q_joint)(joint_obs, learner.actions.joint(candidates.transpose(0, 1)))
    best = candidates[:, int(values.argmax())]
    controls = learner.controls()
    vae_mode, joint_greedy = controls["vae_mode"].act(row), controls["joint_greedy"].act(row)
    for i, agent in enumerate(hopper.agents):
        width = len(vae_mode[agent])
        assert np.allclose(vae_mode[agent], mode[i, :width].numpy()) and np.allclose(joint_greedy[agent], best[i, :width].numpy())


def test_a_short_mujoco_run_records_the_controls(spec, hopper, tmp_path):
    config = TrainConfig(steps=4, batch_size=16, eval_every=2, eval_episodes=1)
    learner = learners.make("cast-bcq", spec, seed=0, **SMALL["cast-bcq"])
    learners.train(learner, hopper, config, learner_name="cast-bcq", out_dir=tmp_path, env_id=HOPPER)
    rows = (tmp_path / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert {"eval_episodes", "vae_mode_return_mean", "joint_greedy_return_mean", "joint_greedy_return_std"} <= set(header)
    last = dict(zip(header, rows[-1].split(","), strict=True))
    assert math.isfinite(float(last["vae_mode_return_mean"])) and math.isfinite(float(last["joint_greedy_return_mean"]))


@pytest.mark.parametrize("name", ["cast-bcq", "i-bcq", "bcq", "mabcq", "icq-ma"])
def test_state_observations_read_the_global_state(name, spec, hopper):
    """observations="state" (the release's CAST-BCQ and MABCQ): every agent's networks read s, so acting needs s, not o_i."""
    learner, metrics = trained(name, spec, hopper, updates=5, observations="state")
    assert all(np.isfinite(float(v)) for v in metrics.values())
    assert learner.encoder.dims == [int(np.prod(spec.state_space.shape))] * len(spec.agents)
    row = observations(hopper, 5)
    with pytest.raises(ValueError, match="global state"):
        learner.act(row)
    state = hopper.states[5]
    acted = learner.act(row, state=state)
    scrambled = learner.act({a: np.zeros_like(v) for a, v in row.items()}, state=state)  # o_i is not read at all
    assert all(np.array_equal(acted[a], scrambled[a]) for a in spec.agents)
    with pytest.raises(ValueError, match="observations must be"):
        learners.make(name, spec, observations="joint", **SMALL[name])
