"""The offline MARL baselines (BC, MA-TD3+BC, IQL, OMAR, CFCQL): training, execution, checkpoints, and each one's defining equation.

Trained on a small dataset of random-action Hopper 3x1 rollouts (three agents,
observation sizes 8, 9, 8: padding and terminations are exercised).
"""

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from test_learners_continuous import HOPPER, rollout_dataset

import learners
from learners import LearnerSpec, TrainConfig
from learners.bc import BCContinuous, BCDiscrete
from learners.cfcql import CFCQL, counterfactual_actions, counterfactual_weights
from learners.common.bcq import StackedVAE
from learners.common.encoding import BoxActions
from learners.common.offline import cem_search, conservative_gap, cql_samples, expectile_loss, per_agent_mse
from learners.experiments.sweep import LEARNERS, SweepConfig, run_sweep
from learners.interface import feature_moments
from learners.iql import IQL, advantage_weights, reward_scale
from learners.matd3bc import MATD3BC, td3bc_actor_loss
from learners.omar import OMAR
from ma_offline_envs import TorchBatch

NETS = {"actor_hidden": (32, 32), "critic_hidden": (32, 32), "device": "cpu"}
SMALL = {
    "bc": {"hidden": (32, 32), "device": "cpu"},
    "matd3bc": NETS,
    "iql": NETS,
    "omar": {**NETS, "cem_samples": 16, "cql_samples": 4},
    "cfcql": {**NETS, "cql_samples": 4},
}
CLASSES = {"bc": BCContinuous, "matd3bc": MATD3BC, "iql": IQL, "omar": OMAR, "cfcql": CFCQL}
SOFTMIN = {"lambda_weights": "softmin", "behavior_hidden": (32, 32), "behavior_samples": 4}  # CFCQL's paper weights
VARIANTS = [(name, {}) for name in SMALL] + [("iql", {"centralized": True}), ("cfcql", SOFTMIN)]
IDS = [name + ("-centralized" if "centralized" in extra else "-softmin" if extra else "") for name, extra in VARIANTS]
SAVED = [(name, {}) for name in SMALL] + [("cfcql", SOFTMIN)]


@pytest.fixture(scope="module")
def hopper():
    return rollout_dataset(HOPPER, episodes=8, seed=0, max_cycles=40)


@pytest.fixture(scope="module")
def spec(hopper):
    return LearnerSpec.from_dataset(hopper)


def observations(dataset, row):
    return {a: dataset.observations[a][row] for a in dataset.agents}


def trained(name, spec, dataset, updates, seed=0, **extra):
    learner = learners.make(name, spec, seed=seed, preset="cpu", **SMALL[name], **extra)
    rng = np.random.default_rng(seed)
    metrics = {}
    for _ in range(updates):
        metrics = learner.update(dataset.sample(32, rng).to_torch())
    return learner, metrics


@pytest.mark.parametrize("name", list(SMALL))
def test_registry_makes_each_baseline(name, spec):
    assert type(learners.make(name, spec, **SMALL[name])) is CLASSES[name]


def test_the_default_sweep_is_still_the_papers_set():
    assert SweepConfig().learners == tuple(LEARNERS)
    labels = [label for label, _, _ in SweepConfig(learners=("omar", "matd3bc")).variants("some/dataset")]
    assert labels == ["OMAR", "MA-TD3+BC"]


@pytest.mark.parametrize(("name", "extra"), VARIANTS, ids=IDS)
def test_trains_without_nan_and_acts_inside_the_box(name, extra, spec, hopper):
    learner, metrics = trained(name, spec, hopper, updates=12, **extra)
    assert isinstance(learner, learners.Learner) and learner.decentralized
    assert metrics and all(np.isfinite(float(v)) for v in metrics.values()), metrics
    assert all(v.dim() == 0 and not v.requires_grad for v in metrics.values())
    for row in (0, 17, 101):
        action = learner.act(observations(hopper, row))
        assert all(spec.action_spaces[a].contains(v) for a, v in action.items()), action


@pytest.mark.parametrize(("name", "extra"), VARIANTS, ids=IDS)
def test_each_agent_acts_on_its_own_observation(name, extra, spec, hopper):
    learner, _ = trained(name, spec, hopper, updates=6, seed=1, **extra)
    rng = np.random.default_rng(0)
    for row in rng.integers(0, len(hopper), size=3):
        mine = observations(hopper, row)
        for other_row in rng.integers(0, len(hopper), size=2):
            other = observations(hopper, other_row)
            for agent in hopper.agents:
                mixed = {a: (mine[a] if a == agent else other[a]) for a in hopper.agents}
                assert np.array_equal(learner.act(mine)[agent], learner.act(mixed)[agent])


@pytest.mark.parametrize(("name", "extra"), SAVED, ids=[name + ("-softmin" if extra else "") for name, extra in SAVED])
def test_save_load_and_resume_are_bit_identical(name, extra, spec, hopper, tmp_path):
    learner, _ = trained(name, spec, hopper, updates=7, seed=2, **extra)  # 7: between two delayed actor steps (every 2nd, 5th)
    rows = [observations(hopper, row) for row in (0, 5, 50)]

    def acts(model):
        return [model.act(obs) for obs in rows]

    def same(a, b):
        return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in x)

    loaded = learners.make(name, spec, seed=99, **SMALL[name], **extra)
    assert not same(acts(loaded), acts(learner))
    learner.save(tmp_path / "ckpt.pt")
    loaded.load(tmp_path / "ckpt.pt")
    assert same(acts(loaded), acts(learner))
    resumed = learners.make(name, spec, seed=98, **SMALL[name], **extra)
    # a copy: torch's Optimizer.load_state_dict keeps the given moment tensors, the two learners would share them
    resumed.load_state_dict(copy.deepcopy(learner.state_dict()))
    rng = np.random.default_rng(5)
    for _ in range(4):  # crosses the next delayed actor step
        batch = hopper.sample(32, rng).to_torch()
        a, b = learner.update(batch), resumed.update(batch)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    for part, other in zip(learner.components().values(), resumed.components().values(), strict=True):
        if isinstance(part, torch.nn.Module):
            assert all(torch.equal(x, y) for x, y in zip(part.state_dict().values(), other.state_dict().values(), strict=True))


# --- discrete BC on a hand-made grid-world batch -------------------------------------
def test_discrete_bc_imitates_each_agents_own_actions():
    agents = ["agent_0", "agent_1"]
    spec = LearnerSpec(
        agents=agents,
        observation_spaces={a: spaces.MultiDiscrete([6, 4]) for a in agents},
        action_spaces={a: spaces.Discrete(3) for a in agents},
        state_space=spaces.MultiDiscrete([6, 4]),
        default_actions={a: np.array(1) for a in agents},
    )
    learner = learners.make("bc", spec, hidden=(16,), lr=1e-2, device="cpu")
    assert type(learner) is BCDiscrete
    cells = torch.tensor([[0, 0], [3, 1], [5, 3], [2, 2]])
    chosen = {"agent_0": torch.tensor([2, 2, 0, 1]), "agent_1": torch.tensor([0, 1, 2, 2])}  # a function of the cell
    obs = {a: cells for a in agents}
    batch = TorchBatch(
        obs, chosen, torch.zeros(4), obs, torch.ones(4), torch.zeros(4, dtype=torch.bool), cells, cells, chosen, torch.ones(4)
    )
    for _ in range(150):
        metrics = learner.update(batch)
    assert float(metrics["bc_loss"]) < 0.1
    for row in range(4):
        action = learner.act({a: cells[row].numpy() for a in agents})
        assert action == {a: int(chosen[a][row]) for a in agents}


# --- each method's defining equation by hand ----------------------------------------------
def test_iql_expectile_loss_and_advantage_weights_by_hand():
    u = torch.tensor([2.0, -2.0, 0.5])  # Q - V
    # |0.7 - 1(u < 0)| u^2: 0.7 * 4, 0.3 * 4, 0.7 * 0.25
    assert torch.allclose(expectile_loss(u, 0.7), torch.tensor([2.8, 1.2, 0.175]))
    # a value below the data's Q is penalized more than one above: V climbs to the upper expectile
    assert expectile_loss(torch.tensor(1.0), 0.9) > expectile_loss(torch.tensor(-1.0), 0.9)
    # exp(3 * A), clipped at 100: exp(-3), 1, exp(3), and 100 for exp(6)
    weights = advantage_weights(torch.tensor([-1.0, 0.0, 1.0, 2.0]), 3.0, 100.0)
    assert torch.allclose(weights, torch.tensor([math.exp(-3), 1.0, math.exp(3), 100.0]))


def test_iql_scales_rewards_so_the_datas_returns_span_1000(spec, hopper):
    returns = hopper.episode_returns
    assert spec.return_range == (returns.min(), returns.max()) and returns.max() > returns.min()
    assert reward_scale((-50.0, 450.0), 1000.0) == 2.0 and reward_scale((-50.0, 450.0), 0.0) == 1.0
    assert reward_scale(None, 1000.0) is None and reward_scale(None, 0.0) == 1.0
    with pytest.raises(ValueError, match="every episode returns 3.0"):
        reward_scale((3.0, 3.0), 1000.0)
    # scale 1000 / 500 = 2 on the data's rewards trains exactly as unscaled training on rewards doubled
    scaled = learners.make("iql", dataclasses.replace(spec, return_range=(0.0, 500.0)), seed=3, **NETS)
    unscaled = learners.make("iql", spec, seed=3, return_span=0.0, **NETS)
    rng = np.random.default_rng(0)
    batches = [hopper.sample(32, rng).to_torch() for _ in range(3)]
    for batch in batches:
        a, b = scaled.update(batch), unscaled.update(dataclasses.replace(batch, rewards=batch.rewards * 2))
        assert all(torch.equal(a[k], b[k]) for k in a), (a, b)
    first = learners.make("iql", spec, seed=3, return_span=0.0, **NETS).update(batches[0])
    assert not torch.equal(
        first["critic_loss"],
        learners.make("iql", dataclasses.replace(spec, return_range=(0.0, 500.0)), seed=3, **NETS).update(batches[0])["critic_loss"],
    )
    # a spec made without the data (as load_run's) acts, and refuses to train with a message that says why
    blind = learners.make("iql", dataclasses.replace(spec, return_range=None), seed=3, **NETS)
    assert all(spec.action_spaces[a].contains(v) for a, v in blind.act(observations(hopper, 0)).items())
    with pytest.raises(ValueError, match="no return_range"):
        blind.update(batch)


def test_feature_moments_by_hand_and_on_the_data(spec, hopper):
    x = np.arange(6, dtype=np.float32).reshape(3, 2)  # columns 0, 2, 4 and 1, 3, 5
    for chunk in (1, 2, 8):
        mean, std = feature_moments(x, chunk=chunk)
        assert np.array_equal(mean, [2.0, 3.0]) and np.allclose(std, math.sqrt(8 / 3))
    for agent in hopper.agents:
        mean, std = spec.observation_moments[agent]
        assert np.allclose(mean, hopper.observations[agent].mean(axis=0)) and np.allclose(std, hopper.observations[agent].std(axis=0))
    assert np.allclose(spec.state_moments[0], hopper.states.mean(axis=0))


def test_matd3bc_normalizes_observations_with_the_datas_moments_and_checkpoints_them(spec, hopper, tmp_path):
    def normalized(observations):
        return {
            a: (torch.as_tensor(o, dtype=torch.float32) - torch.as_tensor(spec.observation_moments[a][0], dtype=torch.float32))
            / torch.as_tensor(spec.observation_moments[a][1] + 1e-3, dtype=torch.float32)
            for a, o in observations.items()
        }

    # TD3+BC's normalization trains exactly as unnormalized training on (o - mean) / (std + 1e-3)
    mine = learners.make("matd3bc", spec, seed=4, **NETS)
    plain = learners.make("matd3bc", spec, seed=4, normalize_observations=False, **NETS)
    rng = np.random.default_rng(1)
    for _ in range(4):  # crosses a delayed actor step
        batch = hopper.sample(32, rng).to_torch()
        by_hand = dataclasses.replace(
            batch, observations=normalized(batch.observations), next_observations=normalized(batch.next_observations)
        )
        a, b = mine.update(batch), plain.update(by_hand)
        assert all(torch.equal(a[k], b[k]) for k in a), (a, b)
    row = observations(hopper, 3)
    assert all(np.array_equal(mine.act(row)[k], v) for k, v in plain.act(normalized(row)).items())
    # a learner made without the data (load_run's spec) takes the moments from the checkpoint, and refuses to train before
    blind = learners.make("matd3bc", dataclasses.replace(spec, observation_moments=None), seed=5, **NETS)
    with pytest.raises(ValueError, match="has none: build the spec"):
        blind.update(batch)
    mine.save(tmp_path / "matd3bc.pt")
    blind.load(tmp_path / "matd3bc.pt")
    assert all(np.array_equal(blind.act(row)[k], v) for k, v in mine.act(row).items())
    # reading the global state, the networks normalize it with the state's moments
    on_state = learners.make("matd3bc", spec, seed=4, observations="state", **NETS)
    assert torch.allclose(on_state.normalizer.mean0, torch.as_tensor(spec.state_moments[0], dtype=torch.float32))


def test_td3bc_actor_loss_is_normalized_q_plus_mse():
    q = torch.tensor([1.0, -3.0], requires_grad=True)
    bc = torch.tensor(0.5)
    loss = td3bc_actor_loss(q, bc, alpha=2.5)  # lambda = 2.5 / mean|Q| = 1.25; -1.25 * mean Q (-1) + 0.5
    assert loss.item() == pytest.approx(1.75)
    loss.backward()
    assert torch.allclose(q.grad, torch.tensor([-0.625, -0.625]))  # lambda carries no gradient
    # the BC term is torch's mse_loss per agent over its real dims only (agent_1's padded slot is ignored)
    box = BoxActions(["agent_0", "agent_1"], {"agent_0": spaces.Box(-1, 1, (2,)), "agent_1": spaces.Box(-1, 1, (1,))}, torch.device("cpu"))
    pi = torch.tensor([[[0.5, -0.5]], [[1.0, 0.0]]])
    data = torch.tensor([[[0.0, 0.5]], [[0.0, 0.0]]])
    assert torch.allclose(per_agent_mse(pi, data, box), torch.tensor([(0.25 + 1.0) / 2, 1.0]))


def test_omar_search_finds_a_higher_q_action_than_the_actor_on_a_hand_built_critic():
    box = BoxActions(["agent_0", "agent_1"], {a: spaces.Box(-1, 1, (2,)) for a in ("agent_0", "agent_1")}, torch.device("cpu"))
    peak = torch.tensor([[0.6, -0.3], [-0.8, 0.4]]).view(2, 1, 1, 2)  # each agent's best action

    def q_fn(candidates):  # (N, rows, k, W) -> (N, rows, k)
        return -(candidates - peak).square().sum(dim=-1)

    generator = torch.Generator().manual_seed(0)
    best, best_q = cem_search(q_fn, 5, box, mu=0.0, sigma=2.0, iterations=2, samples=50, elites=5, generator=generator)
    actor = torch.zeros(2, 5, 1, 2)  # the actor's action: the box's center
    assert best.shape == (2, 5, 2) and (best.abs() <= 1).all()
    assert (best_q > q_fn(actor)[..., 0]).all()
    assert torch.allclose(best_q, q_fn(best.unsqueeze(2))[..., 0])
    assert (best - peak[:, :, 0]).abs().max() < 0.35


def test_cql_regularizer_is_positive_where_the_dataset_action_looks_worse():
    # T logsumexp(Q_j / T) - Q_data
    assert conservative_gap(torch.tensor(0.0), torch.tensor([1.0, 1.0])).item() == pytest.approx(1 + math.log(2))
    assert conservative_gap(torch.tensor(5.0), torch.tensor([0.0, 0.0])).item() == pytest.approx(math.log(2) - 5)
    assert conservative_gap(torch.tensor(0.0), torch.tensor([1.0, 1.0]), 0.5).item() == pytest.approx(1 + 0.5 * math.log(2))
    # the sampled actions' log-densities: uniform on [-1, 1]^d is -d log 2; the noise's is N(0, 0.2^2)'s
    box = BoxActions(["a", "b"], {"a": spaces.Box(-1, 1, (3,)), "b": spaces.Box(-1, 1, (2,))}, torch.device("cpu"))
    centers = torch.zeros(2, 4, 3)
    sampled, log_density = cql_samples(centers, centers, 5, 0.2, box, torch.Generator().manual_seed(0))
    assert sampled.shape == (2, 4, 15, 3) and log_density.shape == (2, 4, 15)
    assert torch.allclose(log_density[:, :, :5], torch.tensor([-3 * math.log(2), -2 * math.log(2)]).view(2, 1, 1))
    assert (sampled[1, :, :, 2] == 0).all()  # agent b's padded slot stays 0
    noise = torch.distributions.Normal(0.0, 0.2)
    expected = noise.log_prob(sampled[0, :, 5:]).sum(-1)  # the noisy ones are not clamped at this noise level, mostly
    inside = (sampled[0, :, 5:].abs() < 1).all(dim=-1)
    assert torch.allclose(log_density[0, :, 5:][inside], expected[inside], atol=1e-5)


def test_cfcql_replaces_one_agent_at_a_time():
    dataset = torch.tensor([[[1.0]], [[2.0]]])  # (N = 2, B = 1, W = 1)
    replacements = torch.tensor([[[[10.0], [11.0]]], [[[20.0], [21.0]]]])  # (N, B, k = 2, W)
    joint = counterfactual_actions(dataset, replacements)  # (N, B, k, N, W)
    assert joint[0, 0, :, :, 0].tolist() == [[10.0, 2.0], [11.0, 2.0]]
    assert joint[1, 0, :, :, 0].tolist() == [[1.0, 20.0], [1.0, 21.0]]
    # a critic that only cares about agent_1's action: agent_0's samples tie with the data (gap log k), agent_1's look worse
    q = lambda joint_actions: -(joint_actions[..., 1, 0] - 2.0).abs()  # noqa: E731
    values = q(joint)[:, 0]  # (N, k)
    gaps = conservative_gap(q(dataset.transpose(0, 1))[0].expand(2), values)
    assert gaps[0].item() == pytest.approx(math.log(2))  # agent_0's samples look as good as the data
    assert gaps[1].item() < 0


def test_cfcql_softmin_weights_by_hand():
    # lambda_i = exp(-tau r_i) / sum_j exp(-tau r_j), r_i = log(pi_i / mu_i): 3 agents (dim 0), 2 rows
    log_ratio = torch.tensor([[0.5, 2.0], [1.5, 2.0], [-1.0, 2.0]])
    tau = 2.0
    row0 = [math.exp(-tau * r) for r in (0.5, 1.5, -1.0)]
    expected = torch.tensor([[row0[0] / sum(row0), 1 / 3], [row0[1] / sum(row0), 1 / 3], [row0[2] / sum(row0), 1 / 3]])
    weights = counterfactual_weights(log_ratio, tau)
    assert torch.allclose(weights, expected)
    assert weights[:, 0].argmax() == 2 and weights[:, 0].argmin() == 1  # the agent furthest from the data weighs least
    assert torch.allclose(weights.sum(dim=0), torch.ones(2))
    assert torch.allclose(counterfactual_weights(log_ratio, 0.0), torch.full((3, 2), 1 / 3))  # tau = 0: uniform


def test_behavior_density_is_the_importance_sampling_estimate():
    # log (1/L) sum_l N(a; dec(o, z_l), s^2) N(z_l; 0, 1) / N(z_l; mean, std), checked member by member with torch.distributions
    low, high = torch.tensor([[[-1.0, -1.0]], [[-1.0, 0.0]]]), torch.tensor([[[1.0, 1.0]], [[1.0, 0.0]]])  # member 1: one real dim
    vae = StackedVAE(
        2,
        3,
        low,
        high,
        (8,),
        2,
        log_std_range=(-4.0, 15.0),
        latent_clip=0.5,
        execution_samples=1,
        generator=torch.Generator().manual_seed(0),
    )
    obs, actions = torch.randn(2, 4, 3), torch.tensor([[[0.3, -0.2]] * 4, [[0.5, 0.0]] * 4])
    noise, mask, std = torch.randn(2, 4, 5, 2), (high > low).float(), 0.35
    estimate = vae.log_density(obs, actions, noise, mask, std)
    for m, dims in ((0, 2), (1, 1)):
        mean, log_std = vae.encoder(torch.cat([obs, actions], dim=-1))[m].chunk(2, dim=-1)
        log_std = log_std.clamp(-4.0, 15.0)
        z = mean.unsqueeze(1) + log_std.exp().unsqueeze(1) * noise[m]  # (rows, L, latent)
        decoded = torch.stack([vae.decode(obs, z[:, j].unsqueeze(0).expand(2, -1, -1))[m] for j in range(5)], dim=1)
        log_p = torch.distributions.Normal(decoded[..., :dims], std).log_prob(actions[m].unsqueeze(1)[..., :dims]).sum(-1)
        log_prior = torch.distributions.Normal(0.0, 1.0).log_prob(z).sum(-1)
        log_q = torch.distributions.Normal(mean.unsqueeze(1), log_std.exp().unsqueeze(1)).log_prob(z).sum(-1)
        assert torch.allclose(estimate[m], torch.logsumexp(log_p + log_prior - log_q, dim=-1) - math.log(5), atol=1e-4)


def test_cfcql_softmin_weights_are_per_sample_without_gradient(spec, hopper):
    learner, metrics = trained("cfcql", spec, hopper, updates=6, **SOFTMIN)
    assert "behavior_loss" in metrics and 1 / 3 <= float(metrics["lambda_max"]) <= 1
    batch = hopper.sample(32, np.random.default_rng(1)).to_torch()
    policy = learner.pi(learner.encoder.stacked(batch.observations))
    weights = learner.lambda_weights(batch.states, policy)
    assert weights.shape == (3, 32) and not weights.requires_grad and torch.isfinite(weights).all()
    assert torch.allclose(weights.sum(dim=0), torch.ones(32))
    assert (weights.std(dim=1) > 0).any()  # per sample, not one weight per agent
    assert set(learner.components()) >= {"behavior", "behavior_optimizer"}
    with pytest.raises(ValueError, match="lambda_weights"):
        learners.make("cfcql", spec, **SMALL["cfcql"], lambda_weights="softmax")


def test_cfcql_uniform_weights_reproduce_the_numbers_before_softmin(spec, hopper):
    # recorded from the learner before lambda_weights existed (seed 0, 12 updates of 32 rows), on a CPU of each kernel
    # family PyTorch picks (AVX2: 2026-12, AVX-512: 2026-12-24, where 438f5dc^ and this tree gave the same bits).
    # Twelve Adam steps carry the two families' last-bit differences to 3.6e-4 relative, so each is compared with its
    # own numbers to float32 precision; another family is held to 2e-3, a few times that measured spread.
    recorded = {
        "AVX2": {
            "td_loss": 1.622907042503357,
            "cql_loss": 5.582873821258545,
            "q_mean": 0.1711018681526184,
            "actor_loss": -0.27273979783058167,
        },
        "AVX512": {
            "td_loss": 1.623488426208496,
            "cql_loss": 5.582937240600586,
            "q_mean": 0.17105303704738617,
            "actor_loss": -0.27272605895996094,
        },
    }
    capability = torch.backends.cpu.get_cpu_capability()
    expected, rel = (recorded[capability], 1e-5) if capability in recorded else (recorded["AVX2"], 2e-3)
    for extra in ({}, {"lambda_weights": "uniform"}):
        learner, metrics = trained("cfcql", spec, hopper, updates=12, **extra)
        assert set(metrics) == set(expected) and not hasattr(learner, "behavior")
        assert {k: float(v) for k, v in metrics.items()} == pytest.approx(expected, rel=rel)
    # its checkpoints keep the config record of before, so those still load
    assert not {"lambda_weights", "cf_tau", "behavior_hidden"} & set(learner.state_dict()["config"])


@pytest.mark.parametrize("name", list(SMALL))
def test_trains_through_the_training_loop_with_evaluation(name, spec, hopper, tmp_path):
    learner = learners.make(name, spec, seed=0, preset="cpu", **SMALL[name])
    config = TrainConfig(steps=10, batch_size=32, eval_every=10, eval_episodes=1)
    history = learners.train(learner, hopper, config, learner_name=name, out_dir=tmp_path, run_config={"preset": "cpu"})
    assert history[-1]["step"] == 10 and np.isfinite(history[-1]["return_mean"])
    record = json.loads((tmp_path / "config.json").read_text())["learner_config"]
    assert record["resolved_device"] == "cpu" and record["hidden" if name == "bc" else "actor_hidden"] == [32, 32]


def test_the_sweep_runs_the_baselines_when_asked(minari_root, tmp_path):
    from test_sweep import DATASET, write_tiny_dataset

    write_tiny_dataset(minari_root)
    names = tuple(SMALL)
    config = SweepConfig(learners=names, datasets=(DATASET,), seeds=1, steps=2, eval_every=2, eval_episodes=1, ablations_on=None)
    results = run_sweep(tmp_path / "sweep", config, progress=False)
    assert len(results) == len(names) and all(np.isfinite(r["final_return"]) for r in results)
    table = (tmp_path / "sweep" / "results.md").read_text()
    for label in ("BC", "MA-TD3+BC", "IQL", "OMAR", "CFCQL"):
        assert f"| {label} |" in table
