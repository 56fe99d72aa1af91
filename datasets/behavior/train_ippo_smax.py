"""IPPO or MAPPO on a SMAX map: the behavior policies of the ``smax/<map>-*`` datasets.

Independent PPO (de Witt et al. 2020, "Is Independent Learning All You Need in
the StarCraft Multi-Agent Challenge?") with one actor and one critic shared by
every ally, each a ReLU MLP over the ally's observation and the one-hot of its
index. With ``--critic world-state`` it is MAPPO (Yu et al. 2022, "The Surprising
Effectiveness of PPO in Cooperative Multi-Agent Games"): the critic reads SMAX's
``world_state`` (every unit's features) and the ally's one-hot instead, as
JaxMARL's MAPPO does; the actor, and so the exported policy, is the same MLP
over the ally's own observation. Unavailable actions get the logit `MASKED_LOGIT` before the softmax, so
the policy never samples them and their gradient is zero. The environment is
JaxMARL's ``HeuristicEnemySMAX`` on the scenario `ma_offline_envs.smax` uses,
with its default arguments and the same 100-step limit, so the policy acts in
the datasets' environment; `num_envs` copies step together under jax.vmap and
one jitted call makes a whole update (rollout, GAE, epochs of minibatch SGD).

The settings are JaxMARL's IPPO-for-SMAX baseline's (learning rate 0.004 annealed
linearly, PPO clip 0.05, entropy 0.01, gradient norm 0.25, 4 epochs of 4
minibatches, gamma 0.99, GAE lambda 0.95), with an MLP in place of its GRU and
fewer parallel environments, for one CPU core. JaxMARL's MAPPO-for-SMAX settings
differ in learning rate 0.002, clip 0.2 and entropy 0: pass them as flags.

Every `checkpoint_every` updates the actor is evaluated over `eval_episodes`
fixed-key episodes, sampling as the behavior policy does, and exported to
``actor_<update>.safetensors`` (numpy arrays in torch layout, out x in, read by
`ma_offline_envs.smax.policy`); ``checkpoints.jsonl`` logs win rate, return and
wall time. An interrupted run resumes from its last checkpoint (the environments
restart, so a resumed run is not bit-identical to an uninterrupted one); every file
is written atomically, the training state last, and a folder that holds a run of
another config is refused rather than resumed (a longer ``updates`` would restart
the learning-rate schedule). A run longer than a session can be committed part-way
(config, log, state and the actors it needs) and resumed in a fresh clone.

    XLA_FLAGS=... python datasets/behavior/train_ippo_smax.py --map 3s_vs_3z --updates 300
"""

from __future__ import annotations

import os

# One core: XLA's CPU backend would otherwise start a thread per core.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, NamedTuple  # noqa: E402

import numpy as np  # noqa: E402

from ma_offline_envs.data.files import write_atomic  # noqa: E402
from ma_offline_envs.smax.policy import MASKED_LOGIT  # noqa: E402
from ma_offline_envs.smax.smax import DEFAULT_MAX_CYCLES, _quiet_jaxmarl_import, _scenario  # noqa: E402

with _quiet_jaxmarl_import():
    import flax.linen as nn  # noqa: E402
    import flax.serialization  # noqa: E402
    import jax  # noqa: E402
    import jax.numpy as jnp  # noqa: E402
    import optax  # noqa: E402
    from jaxmarl.environments.smax import HeuristicEnemySMAX  # noqa: E402
from safetensors.numpy import save  # noqa: E402

RUNS = Path(__file__).resolve().parent / "runs"
CRITIC_INPUTS = ("local", "world-state")
STATE_FILE = "train_state.msgpack"  # parameters, optimizer state and the update they are at: a run resumes from it
EVAL_SEED = 12_345  # the evaluation episodes' keys: jax.random.split(PRNGKey(EVAL_SEED), eval_episodes), every checkpoint


@dataclasses.dataclass
class Config:
    map_name: str = "3s_vs_3z"  # a map of ma_offline_envs.smax.MAPS (or a JaxMARL built-in map)
    seed: int = 0
    updates: int = 300  # PPO updates; each takes num_envs * num_steps environment steps
    num_envs: int = 64  # environments stepped together under vmap
    num_steps: int = 64  # rollout length per environment per update
    hidden: tuple[int, ...] = (128, 128)  # the actor's and the critic's hidden layers
    critic: str = "local"  # CRITIC_INPUTS: "local" (IPPO: the ally's observation) or "world-state" (MAPPO)
    lr: float = 0.004  # Adam's learning rate, annealed linearly to 0 over `updates`
    epochs: int = 4
    minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.05  # the PPO ratio clip, and the value clip
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.25
    checkpoint_every: int = 20  # updates between evaluated, exported checkpoints (the last update always is one)
    eval_episodes: int = 256


class Transition(NamedTuple):
    inputs: jax.Array  # (E, N, obs + N): observation and ally one-hot
    critic_inputs: jax.Array  # (E, N, C + N): the same (IPPO) or the world state and ally one-hot (MAPPO)
    masks: jax.Array  # (E, N, A) bool
    actions: jax.Array  # (E, N)
    log_probs: jax.Array
    values: jax.Array
    rewards: jax.Array  # (E, N): the team reward, the same for every ally
    dones: jax.Array  # (E, N): the episode ended at this step (SMAX then resets the environment)


class MLP(nn.Module):
    """ReLU hidden layers, then a linear head; orthogonal initialisation as in PPO implementations."""

    hidden: tuple[int, ...]
    out: int
    head_scale: float

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.hidden):
            x = nn.relu(nn.Dense(width, kernel_init=nn.initializers.orthogonal(np.sqrt(2)), name=f"hidden_{i}")(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.head_scale), name="head")(x)


def make_env(map_name: str) -> HeuristicEnemySMAX:
    """The datasets' SMAX environment (`ma_offline_envs.smax`'s scenario, default arguments, its 100-step limit)."""
    return HeuristicEnemySMAX(scenario=_scenario(map_name), max_steps=DEFAULT_MAX_CYCLES)


def masked_logits(actor: MLP, params: Any, inputs: jax.Array, masks: jax.Array) -> jax.Array:
    return jnp.where(masks, actor.apply(params, inputs), MASKED_LOGIT)


def export_actor(params: Any, path: Path, num_allies: int) -> None:
    """The actor's layers as ``hidden.{i}.weight/bias`` and ``logits.weight/bias`` (out x in), float32."""
    layers = params["params"]
    tensors: dict[str, np.ndarray] = {}
    for name, layer in layers.items():
        key = "logits" if name == "head" else name.replace("_", ".")
        tensors[f"{key}.weight"] = np.ascontiguousarray(np.asarray(layer["kernel"], dtype=np.float32).T)
        tensors[f"{key}.bias"] = np.asarray(layer["bias"], dtype=np.float32)
    write_atomic(path, save(tensors, metadata={"num_allies": str(num_allies), "format": "ma_offline_envs smax ippo actor v0"}))


class Trainer:
    """The jitted pieces of one run: `update` (rollout and PPO epochs) and `evaluate`."""

    def __init__(self, config: Config):
        self.config = config
        self.env = make_env(config.map_name)
        self.agents = list(self.env.agents)
        self.num_allies = len(self.agents)
        self.num_actions = int(self.env.action_space(self.agents[0]).n)
        obs_size = int(self.env.observation_space(self.agents[0]).shape[0])
        self.actor = MLP(config.hidden, self.num_actions, 0.01)
        self.critic = MLP(config.hidden, 1, 1.0)
        if config.critic not in CRITIC_INPUTS:
            raise ValueError(f"critic must be one of {CRITIC_INPUTS}, got {config.critic!r}")
        self.input_size = obs_size + self.num_allies
        self.critic_input_size = (self.env.state_size if config.critic == "world-state" else obs_size) + self.num_allies
        batch = config.num_envs * config.num_steps * self.num_allies
        if batch % config.minibatches:
            raise ValueError(f"num_envs * num_steps * allies = {batch} is not divisible by {config.minibatches} minibatches")
        schedule = optax.linear_schedule(config.lr, 0.0, config.updates * config.epochs * config.minibatches)
        self.optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(schedule, eps=1e-5))
        self.update = jax.jit(self._update)
        self.evaluate = jax.jit(self._evaluate)
        self.reset = jax.jit(self._reset)

    def init(self, key: jax.Array) -> tuple[Any, Any]:
        """(params, optimizer state)."""
        actor_key, critic_key = jax.random.split(key)
        params = {
            "actor": self.actor.init(actor_key, jnp.zeros((1, self.input_size))),
            "critic": self.critic.init(critic_key, jnp.zeros((1, self.critic_input_size))),
        }
        return params, self.optimizer.init(params)

    def _with_ids(self, stacked: jax.Array) -> jax.Array:
        ids = jnp.broadcast_to(jnp.eye(self.num_allies), (*stacked.shape[:-1], self.num_allies))
        return jnp.concatenate([stacked, ids], axis=-1)

    def _inputs(self, obs: dict[str, jax.Array]) -> jax.Array:
        return self._with_ids(jnp.stack([obs[a] for a in self.agents], axis=-2))  # (..., N, obs + N)

    def _critic_inputs(self, obs: dict[str, jax.Array], inputs: jax.Array) -> jax.Array:
        if self.config.critic == "local":
            return inputs
        world = obs["world_state"][..., None, :]  # (..., 1, C): SMAX's global state, one per environment
        return self._with_ids(jnp.broadcast_to(world, (*world.shape[:-2], self.num_allies, world.shape[-1])))

    def _masks(self, state: Any) -> jax.Array:
        avail = self.env.get_avail_actions(state)
        return jnp.stack([avail[a] for a in self.agents]).astype(bool)

    def _reset(self, key: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        """`num_envs` fresh environments: (states, inputs, critic inputs, masks)."""
        obs, states = jax.vmap(self.env.reset)(jax.random.split(key, self.config.num_envs))
        inputs = self._inputs(obs)
        return states, inputs, self._critic_inputs(obs, inputs), jax.vmap(self._masks)(states)

    def _update(self, params, opt_state, env, key):
        config = self.config

        def env_step(carry, _):
            states, inputs, critic_inputs, masks, key = carry
            key, act_key, step_key = jax.random.split(key, 3)
            logits = masked_logits(self.actor, params["actor"], inputs, masks)
            actions = jax.random.categorical(act_key, logits)
            log_probs = jnp.take_along_axis(jax.nn.log_softmax(logits), actions[..., None], axis=-1)[..., 0]
            values = self.critic.apply(params["critic"], critic_inputs)[..., 0]
            step_keys = jax.random.split(step_key, config.num_envs)
            joint = {a: actions[:, i] for i, a in enumerate(self.agents)}
            obs, states, rewards, dones, _ = jax.vmap(self.env.step)(step_keys, states, joint)  # resets finished episodes
            rewards = jnp.stack([rewards[a] for a in self.agents], axis=-1)
            done = jnp.broadcast_to(dones["__all__"][:, None], rewards.shape)
            transition = Transition(inputs, critic_inputs, masks, actions, log_probs, values, rewards, done)
            next_inputs = self._inputs(obs)
            return (states, next_inputs, self._critic_inputs(obs, next_inputs), jax.vmap(self._masks)(states), key), transition

        key, rollout_key = jax.random.split(key)
        (*env, _), traj = jax.lax.scan(env_step, (*env, rollout_key), None, config.num_steps)
        last_value = self.critic.apply(params["critic"], env[2])[..., 0]

        def gae(carry, t):  # backwards: A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
            advantage, next_value = carry
            not_done = 1.0 - t.dones
            delta = t.rewards + config.gamma * next_value * not_done - t.values
            advantage = delta + config.gamma * config.gae_lambda * not_done * advantage
            return (advantage, t.values), advantage

        _, advantages = jax.lax.scan(gae, (jnp.zeros_like(last_value), last_value), traj, reverse=True)
        targets = advantages + traj.values

        def loss_fn(params, batch):
            t, advantages, targets = batch
            logits = masked_logits(self.actor, params["actor"], t.inputs, t.masks)
            log_softmax = jax.nn.log_softmax(logits)
            log_probs = jnp.take_along_axis(log_softmax, t.actions[..., None], axis=-1)[..., 0]
            ratio = jnp.exp(log_probs - t.log_probs)
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            clipped = jnp.clip(ratio, 1 - config.clip_eps, 1 + config.clip_eps)
            actor_loss = -jnp.minimum(ratio * advantages, clipped * advantages).mean()
            entropy = -(jnp.exp(log_softmax) * log_softmax).sum(-1).mean()  # masked actions: 0 * finite = 0
            values = self.critic.apply(params["critic"], t.critic_inputs)[..., 0]
            values_clipped = t.values + jnp.clip(values - t.values, -config.clip_eps, config.clip_eps)
            value_loss = 0.5 * jnp.maximum((values - targets) ** 2, (values_clipped - targets) ** 2).mean()
            loss = actor_loss + config.vf_coef * value_loss - config.ent_coef * entropy
            return loss, {"actor_loss": actor_loss, "value_loss": value_loss, "entropy": entropy}

        flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[3:]), (traj, advantages, targets))  # (T * E * N, ...)
        size = flat[1].shape[0]

        def epoch(carry, _):
            params, opt_state, key = carry
            key, perm_key = jax.random.split(key)
            order = jax.random.permutation(perm_key, size).reshape(config.minibatches, -1)

            def minibatch(carry, idx):
                params, opt_state = carry
                (_, logs), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, jax.tree.map(lambda x: x[idx], flat))
                updates, opt_state = self.optimizer.update(grads, opt_state)
                return (optax.apply_updates(params, updates), opt_state), logs

            (params, opt_state), logs = jax.lax.scan(minibatch, (params, opt_state), order)
            return (params, opt_state, key), logs

        (params, opt_state, _), logs = jax.lax.scan(epoch, (params, opt_state, key), None, config.epochs)
        logs = jax.tree.map(jnp.mean, logs) | {"reward_per_step": traj.rewards[..., 0].mean()}
        return params, opt_state, tuple(env), logs

    def _evaluate(self, actor_params) -> dict[str, jax.Array]:
        """Win rate and mean return over fixed-key episodes, sampling as the behavior policy (no automatic reset)."""
        keys = jax.random.split(jax.random.PRNGKey(EVAL_SEED), self.config.eval_episodes)

        def episode(key):
            key, reset_key = jax.random.split(key)
            obs, state = self.env.reset(reset_key)

            def step(carry, _):
                state, obs, key, done, total, won = carry
                key, act_key, step_key = jax.random.split(key, 3)
                logits = masked_logits(self.actor, actor_params, self._inputs(obs), self._masks(state))
                actions = jax.random.categorical(act_key, logits)
                obs, state, rewards, dones, _ = self.env.step_env(step_key, state, {a: actions[i] for i, a in enumerate(self.agents)})
                alive = state.state.unit_alive
                now_won = alive[: self.num_allies].any() & ~alive[self.num_allies :].any()
                total = total + jnp.where(done, 0.0, rewards[self.agents[0]])
                won = won | (~done & now_won)
                return (state, obs, key, done | dones["__all__"], total, won), None

            init = (state, obs, key, jnp.bool_(False), jnp.float32(0.0), jnp.bool_(False))
            (_, _, _, _, total, won), _ = jax.lax.scan(step, init, None, DEFAULT_MAX_CYCLES)
            return total, won

        returns, wins = jax.vmap(episode)(keys)
        return {"win_rate": wins.mean(), "return_mean": returns.mean()}


def train(config: Config, run_dir: Path, log: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) `config` in `run_dir`; returns the checkpoint records."""
    run_dir.mkdir(parents=True, exist_ok=True)
    config_path, records_path, state_path = run_dir / "config.json", run_dir / "checkpoints.jsonl", run_dir / STATE_FILE
    wanted = json.loads(json.dumps(dataclasses.asdict(config)))  # tuples as lists, as the file stores them
    if state_path.is_file() and config_path.is_file() and (saved := json.loads(config_path.read_text())) != wanted:
        differ = sorted(k for k in wanted.keys() | saved.keys() if wanted.get(k) != saved.get(k))
        raise ValueError(
            f"{run_dir} holds a run of another config (differs in {', '.join(differ)}): resuming would mix the two "
            "(a longer `updates` restarts the learning-rate schedule); pass another --out"
        )
    write_atomic(config_path, (json.dumps(wanted, indent=2) + "\n").encode())
    began, cpu_began = time.perf_counter(), time.process_time()  # compilation counts
    trainer = Trainer(config)
    params, opt_state = trainer.init(jax.random.PRNGKey(config.seed))
    records = [json.loads(line) for line in records_path.read_text().splitlines()] if records_path.is_file() else []
    start, wall, cpu = 0, 0.0, 0.0
    if state_path.is_file():  # the commit point: records after its update belong to a checkpoint that was cut short
        state = flax.serialization.from_bytes({"update": 0, "params": params, "opt_state": opt_state}, state_path.read_bytes())
        start, params, opt_state = int(state["update"]), state["params"], state["opt_state"]
        records = [r for r in records if r["update"] <= start]
        wall, cpu = records[-1]["wall_s"], records[-1]["cpu_s"]
    else:
        records = []  # a log without a state is a run that never reached its first checkpoint
    write_atomic(records_path, "".join(json.dumps(r) + "\n" for r in records).encode())
    if start >= config.updates:
        return records
    key = jax.random.fold_in(jax.random.PRNGKey(config.seed), start)  # a resumed run draws new keys from its update count
    key, reset_key = jax.random.split(key)
    env = trainer.reset(reset_key)
    for update in range(start + 1, config.updates + 1):
        key, update_key = jax.random.split(key)
        params, opt_state, env, logs = trainer.update(params, opt_state, env, update_key)
        if update % config.checkpoint_every and update != config.updates:
            continue
        evaluation = {k: float(v) for k, v in trainer.evaluate(params["actor"]).items()}
        export_actor(params["actor"], run_dir / f"actor_{update:05d}.safetensors", trainer.num_allies)
        record = {
            "update": update,
            "env_steps": update * config.num_envs * config.num_steps,
            "wall_s": round(time.perf_counter() - began + wall, 1),  # on a shared core: see cpu_s
            "cpu_s": round(time.process_time() - cpu_began + cpu, 1),  # this process's CPU time, compilation included
            **evaluation,
            **{k: float(v) for k, v in logs.items()},
        }
        records.append(record)
        with records_path.open("a") as f:
            f.write(json.dumps(record) + "\n")
        write_atomic(state_path, flax.serialization.to_bytes({"update": update, "params": params, "opt_state": opt_state}))
        if log:
            print(
                f"{config.map_name} update {update}: win rate {record['win_rate']:.3f}, return {record['return_mean']:.3f}, "
                f"{record['wall_s']:.0f} s wall, {record['cpu_s']:.0f} s CPU",
                flush=True,
            )
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for field in dataclasses.fields(Config):
        flag = f"--{field.name.replace('_', '-')}"
        if field.name == "hidden":
            parser.add_argument(flag, type=int, nargs="+", default=list(field.default))
        else:
            parser.add_argument(flag, dest=field.name, type={"int": int, "float": float, "str": str}[field.type], default=field.default)
    parser.add_argument("--map", dest="map_name", default=Config.map_name, help="alias of --map-name")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default datasets/behavior/runs/smax-<map>-seed<seed>)")
    args = vars(parser.parse_args())
    out = args.pop("out")
    args["hidden"] = tuple(args["hidden"])
    config = Config(**args)
    train(config, out or RUNS / f"smax-{config.map_name}-seed{config.seed}")


if __name__ == "__main__":
    main()
