"""The many-agent discrete learners (issue 14) on a small SMAX-like masked task written here: no jaxmarl needed.

`Squad` has SMAX's shape: N agents, actions 0-3 move, 4 stop (the default), 5+ attack,
attacks available only at random, dead agents may only stop, an unavailable action
raises. The learners are CAST-BCQ's many-agent form, and I-BCQ, MABCQ and ICQ-MA with masks.
"""

import dataclasses
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

import learners
from learners import LearnerSpec
from learners.bcq_discrete import IndependentBCQDiscrete
from learners.cast_bcq_discrete import CastBCQDiscrete
from learners.cast_bcq_many_discrete import CastBCQManyDiscrete
from learners.experiments.runs import execute
from learners.experiments.sweep import SweepConfig, planned_runs
from learners.icq_ma_discrete import ICQMADiscrete
from learners.mabcq_discrete import MABCQDiscrete
from ma_offline_envs import create_dataset, load_dataset

STOP = 4
OBS_DIM = 6


class Squad(ParallelEnv):
    """N agents near a target; reward: how many alive agents attack the target `focus` this step (a team reward)."""

    metadata = {"name": "squad_v0", "render_modes": []}

    def __init__(self, n_agents: int = 5, n_actions: int = 8, max_cycles: int = 8):
        self.n_actions, self.max_cycles = n_actions, max_cycles
        self.possible_agents = [f"ally_{i}" for i in range(n_agents)]
        self.agents = []
        self.state_space = spaces.Box(-1.0, 1.0, (2 * n_agents + n_actions,), np.float32)  # positions, alive flags, one-hot focus

    def state(self):
        if not hasattr(self, "x"):
            raise RuntimeError("state() before reset()")
        return np.concatenate([self.x, self.alive, np.eye(self.n_actions)[self.focus]]).astype(np.float32)

    def observation_space(self, agent):
        return spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)

    def action_space(self, agent):
        return spaces.Discrete(self.n_actions)

    def _out(self):
        observations, infos = {}, {}
        for i, agent in enumerate(self.possible_agents):
            alive = self.alive[i]
            mask = np.zeros(self.n_actions, np.int8)
            mask[STOP] = 1
            if alive:
                mask[:STOP] = 1
                mask[5:] = self.np_random.random(self.n_actions - 5) < 0.5  # enemies in range
            observations[agent] = (
                np.array([self.x[i], self.focus / self.n_actions, self.steps / self.max_cycles, 1, 0, 0]) * alive
            ).astype(np.float32)
            infos[agent] = {"action_mask": mask}
        return observations, infos

    def reset(self, seed=None, options=None):
        self.np_random = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.x = self.np_random.uniform(-1, 1, len(self.agents))
        self.alive = np.ones(len(self.agents), bool)
        self.focus, self.steps = int(self.np_random.integers(5, self.n_actions)), 0
        self.last_masks = self._out()[1]
        return self._out()[0], self.last_masks

    def step(self, actions):
        for agent, action in actions.items():
            if not self.last_masks[agent]["action_mask"][int(action)]:
                raise ValueError(f"{agent}'s action {action} is not available")
        reward = float(sum(int(actions[a]) == self.focus for a in self.agents)) / len(self.agents)
        moves = np.array([(0, 0.1, 0, -0.1, 0)[int(actions[a])] if int(actions[a]) < 5 else 0 for a in self.agents])
        self.x = np.clip(self.x + moves, -1, 1)
        self.alive &= self.np_random.random(len(self.agents)) > 0.1
        self.steps += 1
        done, truncated = not self.alive.any(), self.steps >= self.max_cycles
        observations, self.last_masks = self._out()
        result = (
            observations,
            {a: reward for a in self.agents},
            {a: done for a in self.agents},
            {a: truncated and not done for a in self.agents},
            self.last_masks,
        )
        if done or truncated:
            self.agents = []
        return result


def make_squad(**kwargs):
    return Squad(**kwargs)


ENV = "test_smax_learners:make_squad"
MANY = ["cast-bcq-many", "i-bcq", "icq-ma", "mabcq"]


def squad_dataset(root, n_agents=5, n_actions=8, episodes=12):
    kwargs = {"n_agents": n_agents, "n_actions": n_actions}
    name = f"mine/squad-{n_agents}x{n_actions}-v0"
    defaults = {f"ally_{i}": STOP for i in range(n_agents)}
    create_dataset(name, ENV, "random", episodes=episodes, env_kwargs=kwargs, default_actions=defaults, root=root, progress=False)
    return load_dataset(name, root=root)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("squad")


@pytest.fixture(scope="module")
def dataset(root):
    return squad_dataset(root)


@pytest.fixture(scope="module")
def spec(dataset):
    return LearnerSpec.from_dataset(dataset)


def trained(name, spec, dataset, seed=0, updates=20, **hyper):
    learner = learners.make(name, spec, seed=seed, **hyper)
    rng = np.random.default_rng(seed)
    for _ in range(updates):
        metrics = learner.update(dataset.sample(32, rng).to_torch())
    return learner, metrics


def random_inputs(spec, rng):
    """Observations and masks of every agent: stop always available, each other action with probability 1/2, some agents dead."""
    observations, masks = {}, {}
    for agent in spec.agents:
        n = spec.action_spaces[agent].n
        dead = rng.random() < 0.2
        mask = np.zeros(n, np.int8) if dead else (rng.random(n) < 0.5).astype(np.int8)
        mask[STOP] = 1
        observations[agent] = rng.uniform(-1, 1, OBS_DIM).astype(np.float32) * (not dead)
        masks[agent] = mask
    return observations, masks


# --- what the registry picks ---------------------------------------------------------------------------------------------


def test_cast_bcq_picks_the_many_agent_class_when_joint_actions_are_too_many(spec, root):
    assert 8**5 > 4096 and isinstance(learners.make("cast-bcq", spec), CastBCQManyDiscrete)
    small = LearnerSpec.from_dataset(squad_dataset(root, n_agents=2, episodes=2))  # 64 joint actions, with masks
    assert small.action_masks and isinstance(learners.make("cast-bcq", small), CastBCQManyDiscrete)  # the one that masks
    unmasked = dataclasses.replace(small, action_masks=False)
    assert isinstance(learners.make("cast-bcq", unmasked), CastBCQDiscrete)  # enumerated
    assert isinstance(learners.make("cast-bcq-many", small), CastBCQManyDiscrete)
    assert isinstance(learners.make("i-bcq", spec, preset="cpu"), IndependentBCQDiscrete)
    assert isinstance(learners.make("icq-ma", spec, preset="cpu"), ICQMADiscrete)
    assert type(learners.make("mabcq", spec, preset="cpu")) is MABCQDiscrete
    assert type(learners.make("mabcq", unmasked)) is MABCQDiscrete
    for name in ("bc", "i-icq"):  # their act() takes no masks: refused before any training
        with pytest.raises(ValueError, match="does not take action masks"):
            learners.make(name, small)
    with pytest.raises(ValueError, match="centralized BCQ enumerates joint actions: 32768 exceed 4096"):
        learners.make("bcq", dataclasses.replace(spec, action_masks=False))
    with pytest.raises(TypeError, match="presets are for"):
        learners.make("cast-bcq", unmasked, preset="cpu")  # the enumerating learner takes none


# --- training, availability, decentralization, checkpoints -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "hyper"),
    [
        ("cast-bcq", {}),
        ("cast-bcq-many", {"partners": "data"}),
        ("cast-bcq-many", {"csaa": False}),
        ("cast-bcq-many", {"subteams": False}),
        ("cast-bcq-many", {"clipped_double_q": False, "advantage_weighting": True}),
        ("i-bcq", {}),
        ("icq-ma", {}),
        ("mabcq", {}),
        ("mabcq", {"transition_normalization": False}),
    ],
)
def test_trains_without_nan(name, hyper, spec, dataset):
    learner, metrics = trained(name, spec, dataset, **hyper)
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    assert all(torch.isfinite(p).all() for p in learner.state_dict()["optimizer"]["state"][0].values())


@pytest.mark.parametrize("name", MANY)
def test_chosen_actions_are_always_available(name, spec, dataset):
    learner, _ = trained(name, spec, dataset, updates=10)
    rng = np.random.default_rng(0)
    for _ in range(200):
        observations, masks = random_inputs(spec, rng)
        chosen = learner.act(observations, action_masks=masks)
        assert all(masks[a][chosen[a]] for a in spec.agents), (chosen, masks)
    # in the environment, which raises on an unavailable action: the harness hands the infos' masks to act
    result = learners.evaluate(learner, ENV, episodes=3, env_kwargs={"n_agents": 5, "n_actions": 8})
    assert len(result.returns) == 3


@pytest.mark.parametrize("name", MANY)
def test_decentralized_agent_i_acts_on_its_own_observation_and_mask(name, spec, dataset):
    learner, _ = trained(name, spec, dataset, seed=1)
    assert learner.decentralized
    rng = np.random.default_rng(1)
    own_mask_mattered = False
    for _ in range(30):
        observations, masks = random_inputs(spec, rng)
        others_obs, others_masks = random_inputs(spec, rng)
        chosen = learner.act(observations, action_masks=masks)
        for agent in spec.agents:
            perturbed_obs = {**others_obs, agent: observations[agent]}
            perturbed_masks = {**others_masks, agent: masks[agent]}
            assert learner.act(perturbed_obs, action_masks=perturbed_masks)[agent] == chosen[agent]
            own_mask_mattered |= learner.act(observations, action_masks={**masks, agent: others_masks[agent]})[agent] != chosen[agent]
    assert own_mask_mattered  # the masks reach the choice


@pytest.mark.parametrize("name", MANY)
def test_save_and_load_give_identical_actions_and_updates(name, spec, dataset, tmp_path):
    learner, _ = trained(name, spec, dataset, seed=2)
    learner.save(tmp_path / "ckpt.pt")
    fresh = learners.make(name, spec, seed=99)
    inputs = [random_inputs(spec, np.random.default_rng(k)) for k in range(20)]

    def actions(model):
        return [model.act(o, action_masks=m) for o, m in inputs]

    assert actions(fresh) != actions(learner)
    fresh.load(tmp_path / "ckpt.pt")
    assert actions(fresh) == actions(learner)
    fresh.load_state_dict(learner.state_dict())  # the sampler's state too: the next update is the same
    batch = dataset.sample(32, np.random.default_rng(5)).to_torch()
    a, b = learner.update(batch), fresh.update(batch)
    assert all(torch.equal(a[k], b[k]) for k in a)


# --- Eq. 8 by hand ---------------------------------------------------------------------------------------------------------


def tiny_spec(n_agents=3, n_actions=2):
    agents = [f"ally_{i}" for i in range(n_agents)]
    return LearnerSpec(
        agents=agents,
        observation_spaces={a: spaces.Box(-1, 1, (2,), np.float32) for a in agents},
        action_spaces={a: spaces.Discrete(n_actions) for a in agents},
        state_space=spaces.Box(-1, 1, (1,), np.float32),
        default_actions={a: np.array(0) for a in agents},
    )


def with_and_critic(learner: CastBCQManyDiscrete) -> CastBCQManyDiscrete:
    """Critic heads Q^1 = relu(k - 1), Q^2 = 2 relu(k - 1), k = how many agents take action 1; Eq. 10 gives 1.1 relu(k - 1)."""
    critic = learner.q_joint
    with torch.no_grad():
        critic.state_weight.zero_()
        critic.action_rows.zero_()
        critic.action_rows[1::2] = 1.0  # row i * 2 + 1: agent i takes action 1, both heads' single unit
        critic.bias.fill_(-1.0)
        critic.rest.weights[0].copy_(torch.tensor([1.0, 2.0]).view(2, 1, 1))
        critic.rest.biases[0].zero_()
    return learner


def test_counterfactual_by_hand_with_the_dataset_partners():
    learner = with_and_critic(CastBCQManyDiscrete(tiny_spec(), critic_hidden=(1,), partners="data", lam=0.9))
    assert learner.enumerated_subteams.shape == (3, 4, 3)  # the 4 subsets of the 2 others, enumerated (4 <= M = 6)
    states = torch.zeros(2, 1)
    actions = torch.tensor([[1, 1], [1, 0], [1, 1]])  # row 0: (1, 1, 1); row 1: (1, 0, 1); default 0
    assert learner.combined(learner.q_joint(states, actions.T.unsqueeze(0)))[0].tolist() == pytest.approx([2.2, 1.1])
    # row 0, any agent: subteams {}, {j}, {k}, {j, k} give k = 3, 2, 2, 1 with a_i and 2, 1, 1, 0 with the default:
    #   1.1 * mean(2 - 1, 1 - 0, 1 - 0, 0 - 0) = 0.825
    # row 1, agent 0: partners (0, 1): k = 2, 2, 1, 1 vs 1, 1, 0, 0: 1.1 * mean(1, 1, 0, 0) = 0.55; agent 1 took the default: 0
    delta = learner.counterfactual(states, learner.partner_teams(states, None, actions, None))
    assert delta.flatten().tolist() == pytest.approx([0.825, 0.55, 0.825, 0.0, 0.825, 0.55])


def test_counterfactual_by_hand_with_the_partners_masked_policies():
    learner = with_and_critic(CastBCQManyDiscrete(tiny_spec(), hidden=(), critic_hidden=(1,), lam=0.9, partners="policy"))
    with torch.no_grad():  # constant G_i and Q~_i: every action passes the threshold, Q~ prefers 1, 1, 0
        for net in (learner.bc, learner.q_individual):
            net.weights[0].zero_()
            net.biases[0].zero_()
        learner.q_individual.biases[0].copy_(torch.tensor([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0]]).unsqueeze(1))
    obs = torch.zeros(3, 1, 2)
    available = torch.tensor([[True, True], [True, False], [True, True]]).unsqueeze(1)  # agent 1 may not take action 1
    assert learner.policy_actions(obs, available)[:, 0].tolist() == [1, 0, 0]
    actions = torch.tensor([[1], [1], [1]])
    teams = learner.partner_teams(torch.zeros(1, 1), obs, actions, available)
    assert teams[:, 0].tolist() == [[1, 0, 0], [1, 1, 0], [1, 0, 1]]
    # agent 0 with partners (0, 0): k <= 1 everywhere, 0; agents 1 and 2: 1.1 * mean(1, 0, 1, 0) = 0.55
    # (were agent 1's mask ignored, its policy would be 1 and agent 0's value 0.55)
    delta = learner.counterfactual(torch.zeros(1, 1), teams)
    assert delta[:, 0].tolist() == pytest.approx([0.0, 0.55, 0.55])


def test_counterfactual_by_hand_with_the_joint_policy_as_partners():
    """partners="joint" (the default): the others play pi(s), the joint critic's best of the sampled candidates."""
    learner = with_and_critic(CastBCQManyDiscrete(tiny_spec(), hidden=(), critic_hidden=(1,), lam=0.9, seed=0))
    assert learner.config.partners == "joint"
    with torch.no_grad():  # constant G_i (every available action passes); Q~ prefers 0 everywhere: the policies' joint action is (1, 0, 0)
        for net in (learner.bc, learner.q_individual):
            net.weights[0].zero_()
            net.biases[0].zero_()
        learner.q_individual.biases[0][:, :, 0] = 1.0
    obs, states = torch.zeros(3, 1, 2), torch.zeros(1, 1)
    available = torch.tensor([[False, True], [True, True], [True, False]]).unsqueeze(1)  # agent 0 only 1, agent 2 only 0
    assert learner.policy_actions(obs, available)[:, 0].tolist() == [1, 0, 0]
    # candidates (1, x, 0): the best has x = 1 (k = 2, value 1.1), drawn with probability 1 - 2^-10
    assert learner.joint_policy(states, obs, available)[:, 0].tolist() == [1, 1, 0]
    teams = learner.partner_teams(states, obs, torch.tensor([[1], [1], [1]]), available)
    assert teams[:, 0].tolist() == [[1, 1, 0], [1, 1, 0], [1, 1, 1]]
    # agents 0 and 1: the other two (1, 0) or masked: k = 2, 1, 2, 1 against 1, 0, 1, 0: 1.1 * mean(1, 0, 1, 0) = 0.55
    # agent 2: partners (1, 1): k = 3, 2, 2, 1 against 2, 1, 1, 0: 1.1 * mean(1, 1, 1, 0) = 0.825
    assert learner.counterfactual(states, teams)[:, 0].tolist() == pytest.approx([0.55, 0.55, 0.825])


def test_the_joint_policy_of_ten_agents_is_the_critics_best_candidate():
    """Against the definition: pi(s) is the best under Q_lam(s, .) of the policies' joint action and the K drawn ones."""
    learner = CastBCQManyDiscrete(tiny_spec(10, 5), seed=3, partner_candidates=7)
    rows = 6
    obs, states = torch.randn(10, rows, 2), torch.randn(rows, 1)
    available = torch.rand(10, rows, 5) < 0.6
    available[:, :, 0] = True  # the default is always available
    draws = torch.Generator().manual_seed(11)
    got = learner.joint_policy(states, obs, available, draws)
    logits, allowed = learner._allowed(obs, available)
    probs = torch.softmax(logits.masked_fill(~allowed, float("-inf")), dim=-1).reshape(10 * rows, -1)
    drawn = torch.multinomial(probs, 7, replacement=True, generator=torch.Generator().manual_seed(11)).view(10, rows, 7)
    own = learner.policy_actions(obs, available)
    with torch.no_grad():
        for row in range(rows):
            candidates = [own[:, row]] + [drawn[:, row, c] for c in range(7)]
            values = [float(learner.combined(learner.q_joint(states[row : row + 1], c.view(1, 1, 10)))) for c in candidates]
            assert got[:, row].tolist() == candidates[int(np.argmax(values))].tolist()
            assert all(bool(allowed[i, row, got[i, row]]) for i in range(10))


# --- MABCQ: I-BCQ with reweighted TD errors ---------------------------------------------------------------------------------


def test_mabcq_without_its_weights_is_i_bcq_and_with_them_is_not(spec, dataset):
    batches = [dataset.sample(32, np.random.default_rng(k)).to_torch() for k in range(4)]

    def run(name, **hyper):
        learner = learners.make(name, spec, seed=3, **hyper)
        for batch in batches:
            metrics = learner.update(batch)
        return learner, metrics

    def same(a, b, part):
        return all(torch.equal(x, y) for x, y in zip(a.components()[part].parameters(), b.components()[part].parameters(), strict=True))

    ibcq, ibcq_metrics = run("i-bcq")
    plain, plain_metrics = run("mabcq", value_deviation=False, transition_normalization=False)
    weighted, weighted_metrics = run("mabcq")
    assert float(plain_metrics["td_weight_max"]) == 1.0  # every w = 1 (batch of 32: softmax(0) * 32 is exact)
    assert all(same(ibcq, plain, part) for part in ("bc", "q", "q_target"))  # the weight models touch nothing else
    assert torch.equal(plain_metrics["q_loss"], ibcq_metrics["q_loss"])
    assert float(weighted_metrics["td_weight_max"]) > 1.0
    assert same(ibcq, weighted, "bc") and not same(ibcq, weighted, "q")  # the weights act on the TD loss only
    untrained = learners.make("mabcq", spec, seed=3)
    assert not same(untrained, plain, "transition") and not same(untrained, plain, "expected_value")  # trained even when unused


def test_mabcq_weights_and_model_losses_by_hand():
    """Agents seeing 2 and 3 numbers (padded to 3); a zeroed output layer makes p_i = N(o_i, I) and Vbar_i = 2."""
    agents = ["ally_0", "ally_1"]
    two = LearnerSpec(
        agents=agents,
        observation_spaces={"ally_0": spaces.Box(-1, 1, (2,), np.float32), "ally_1": spaces.Box(-1, 1, (3,), np.float32)},
        action_spaces={a: spaces.Discrete(3) for a in agents},
        state_space=spaces.Box(-1, 1, (1,), np.float32),
        default_actions={a: np.array(0) for a in agents},
    )
    learner = MABCQDiscrete(two, transition_normalization=False)
    with torch.no_grad():
        for net in (learner.transition, learner.expected_value):
            net.weights[-1].zero_()
            net.biases[-1].zero_()
        learner.expected_value.biases[-1].fill_(2.0)
    obs = torch.tensor([[[0.1, 0.2, 9.0]] * 3, [[0.1, 0.2, 0.3]] * 3])  # ally_0's third number is padding: ignored
    next_obs = obs + torch.tensor([[[1.0, 0.0, -5.0]] * 3, [[1.0, 0.0, 1.0]] * 3])
    actions = torch.tensor([[0, 1, 2], [2, 1, 0]])
    log_p = learner.log_density(obs, actions, next_obs)
    c = 0.5 * math.log(2 * math.pi)
    assert torch.allclose(log_p, torch.tensor([[-0.5 - 2 * c] * 3, [-1.0 - 3 * c] * 3]))

    next_value = torch.tensor([[4.0, 1.0, -1.0], [4.0, 1.0, 3.0]])
    batch = SimpleNamespace(not_done=torch.tensor([1.0, 1.0, 0.0]))
    weights, model_loss = learner.td_weights(batch, obs, actions, next_obs, next_value)
    # lambda_v = V / Vbar = 2, 1/2, then 1 (V < 0; the terminal row); mean 7/6 -> 12/7, 3/7, 6/7 for both agents
    assert not weights.requires_grad and torch.allclose(weights, torch.tensor([[12 / 7, 3 / 7, 6 / 7]] * 2))
    # Vbar: (2 - 4)^2 + (2 - 1)^2 over 3 rows per agent (the terminal row left out); density: -mean log p / dims
    density = (0.5 + 2 * c) / 2 + (1.0 + 3 * c) / 3
    assert float(model_loss.detach()) == pytest.approx(2 * 5 / 3 + density, rel=1e-6)


# --- scale: no joint action is listed -------------------------------------------------------------------------------------


def test_ten_agents_with_seventeen_actions_train_and_act_quickly(root):
    big = squad_dataset(root, n_agents=10, n_actions=17, episodes=4)
    spec = LearnerSpec.from_dataset(big)  # 17^10 = 2e12 joint actions
    start = time.perf_counter()
    with pytest.raises(ValueError, match="exceed max_joint_actions"):
        CastBCQDiscrete(spec)  # refused before any table of joint actions is made
    learner = learners.make("cast-bcq", spec, seed=0)
    assert isinstance(learner, CastBCQManyDiscrete) and learner.enumerated_subteams is None  # 2^9 subteams > M: sampled
    rng = np.random.default_rng(0)
    for _ in range(5):
        metrics = learner.update(big.sample(64, rng).to_torch())
    observations, masks = random_inputs(spec, rng)
    chosen = learner.act(observations, action_masks=masks)
    assert all(masks[a][chosen[a]] for a in spec.agents)
    assert all(np.isfinite(float(v)) for v in metrics.values())
    assert time.perf_counter() - start < 10.0


# --- train and sweep through the registry ----------------------------------------------------------------------------------


def test_a_sweep_run_trains_and_evaluates_the_many_agent_learners(dataset, root, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    ids = (dataset.dataset_id,)
    config = SweepConfig(
        learners=("cast-bcq", "i-bcq", "icq-ma", "mabcq"),
        datasets=ids,
        seeds=1,
        steps=4,
        eval_every=4,
        eval_episodes=1,
        ablations_on=ids[0],
    )
    runs = planned_runs(tmp_path, config)
    labels = {(run.label, run.hyperparameters.get("preset")) for run in runs}
    assert labels >= {("CAST-BCQ", "cpu"), ("I-BCQ", "cpu"), ("ICQ-MA", "cpu"), ("MABCQ", "cpu")}
    for run in runs:  # the three ablations included
        summary = execute(run)
        assert np.isfinite(summary["final_return"])
    loaded = learners.load_run(runs[0].out_dir)  # a "cast-bcq" run folder rebuilds the many-agent class
    assert isinstance(loaded, CastBCQManyDiscrete)
    observations, masks = random_inputs(loaded.spec, np.random.default_rng(0))
    assert all(masks[a][action] for a, action in loaded.act(observations, action_masks=masks).items())
