"""The grid-world speed-ups compute exactly what the plain paths compute (commit 32a412d), so that sealed results stay valid.

Each fast path is compared bit for bit with the path it replaced: the one-scatter one-hot encoder with `encode` per
agent, `torch_sampler` with `sample(...).to_torch()` (the generator left in the same state), and the foreach Adam with
the default per-tensor loop.
"""

import dataclasses

import numpy as np
import pytest
import torch
from gymnasium import spaces

import ma_offline_envs
from learners.common.encoding import ObservationEncoder, encode
from learners.common.networks import adam_foreach

SPACES = {
    "grid": {"agent_0": spaces.MultiDiscrete([5, 3]), "agent_1": spaces.MultiDiscrete([5, 3])},
    "mixed sizes": {"agent_0": spaces.MultiDiscrete([4, 2]), "agent_1": spaces.MultiDiscrete([3, 6])},
    "discrete with start": {"agent_0": spaces.Discrete(4, start=-2), "agent_1": spaces.Discrete(3, start=1)},
}


def plain_views(encoder: ObservationEncoder, observations: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The encoding before the scatter path: `encode` per agent, zero-padded and stacked, and concatenated."""
    each = [encode(encoder.spaces[a], torch.as_tensor(np.asarray(observations[a]))) for a in encoder.agents]
    return torch.stack([torch.nn.functional.pad(e, (0, encoder.width - e.shape[-1])) for e in each]), torch.cat(each, dim=-1)


@pytest.mark.parametrize("name", SPACES)
def test_the_scatter_encoder_equals_one_hot_per_agent(name):
    agent_spaces = SPACES[name]
    encoder = ObservationEncoder(list(agent_spaces), agent_spaces, torch.device("cpu"))
    assert encoder._one_hot is not None  # these spaces take the scatter path
    for space in agent_spaces.values():
        space.seed(3)
    observations = {a: np.stack([s.sample() for _ in range(64)]) for a, s in agent_spaces.items()}
    stacked, joint = plain_views(encoder, observations)
    assert torch.equal(encoder.stacked(observations), stacked) and torch.equal(encoder.joint(observations), joint)
    assert all(torch.equal(x, y) for x, y in zip(encoder.views(observations), (stacked, joint), strict=True))


def test_the_scatter_encoder_refuses_values_outside_the_space():
    encoder = ObservationEncoder(["agent_0", "agent_1"], SPACES["discrete with start"], torch.device("cpu"))
    with pytest.raises(ValueError, match="agent_1's observations lie outside"):
        encoder.stacked({"agent_0": np.array([-2, 1]), "agent_1": np.array([1, 4])})  # agent_1 takes 1..3
    with pytest.raises(ValueError, match="agent_0's observations lie outside"):
        encoder.joint({"agent_0": np.array([-3]), "agent_1": np.array([2])})


def test_torch_sampler_draws_the_batches_sample_draws(minari_root):
    dataset = ma_offline_envs.load_dataset("cliffnav/random-v0", progress=False)
    fast, plain = np.random.default_rng(7), np.random.default_rng(7)
    sampler = dataset.torch_sampler(32)
    for _ in range(3):
        ours, theirs = sampler(fast), dataset.sample(32, plain).to_torch()
        for field in dataclasses.fields(ours):
            x, y = getattr(ours, field.name), getattr(theirs, field.name)
            if isinstance(x, dict):
                assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x), field.name
            else:
                assert (x is None and y is None) or torch.equal(x, y), field.name
    assert fast.bit_generator.state == plain.bit_generator.state
    small = dataset.torch_sampler(32, max_bytes=1)  # a dataset over the limit is sampled as `sample` does
    assert torch.equal(small(np.random.default_rng(1)).rewards, dataset.sample(32, np.random.default_rng(1)).to_torch().rewards)


def test_foreach_adam_is_bit_identical_to_the_default():
    def trained(make_optimizer) -> list[torch.Tensor]:
        torch.manual_seed(0)
        net = torch.nn.Sequential(torch.nn.Linear(10, 32), torch.nn.ReLU(), torch.nn.Linear(32, 5))
        optimizer = make_optimizer(list(net.parameters()))
        data = torch.Generator().manual_seed(1)
        for _ in range(200):
            x, y = torch.randn(16, 10, generator=data), torch.randn(16, 5, generator=data)
            optimizer.zero_grad()
            torch.nn.functional.mse_loss(net(x), y).backward()
            optimizer.step()
        return [p.detach().clone() for p in net.parameters()]

    default = trained(lambda params: torch.optim.Adam(params, lr=1e-3, foreach=False))
    assert all(torch.equal(a, b) for a, b in zip(trained(lambda params: adam_foreach(params, lr=1e-3)), default, strict=True))
