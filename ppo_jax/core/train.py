"""`make_train(config, env) -> train(key)`: the whole PPO loop as scans over iterations, epochs, minibatches.

Read top to bottom, one iteration is: unroll the seed's envs -> merge its observations into the
running statistics (the update trains on them as the rollout normalised them, or, under
`obs_stats_update="before-sgd"` as Brax's, normalised again with the merged statistics) -> the
update's batch and its advantages (`ppo_jax.core.advantage_modes`: GAE or the batch-mean baseline
once over the rollout, or per minibatch over whole unrolls as Brax's PPO) -> `epochs` passes of
shuffled minibatch updates at the rate `learning_rate(config, lr)` -> KL both ways between the old
and the new policy -> metrics.

Everything is a pure function of explicit state (`TrainState`: params, optimiser state, env state,
normaliser, keys), so `jax.vmap(train)(keys)` runs many seeds in one program, and the per-run
values (`Hyperparams`, ppo_jax.core.hyperparams) can be vmapped beside the keys. A Trainer built
for a `Packing` of several objectives, policy families, reward scalings or advantage normalisations
(a packed program, ppo_jax.core.packing) selects each run's by its Hyperparams; with one of each,
the code is that one's, as the config says. Several families share one policy network of every
family's heads, each run acting and learning through its own (`ppo_jax.core.distributions.Chosen`);
`own_state` and `own_metrics` give back what the run's family alone would hold.
`Trainer.run(state, n)` advances a state by n iterations; the host calls it chunk by chunk to show
progress without leaving compiled code inside a chunk, and the result does not depend on the chunk
size.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from ppo_jax.core import distributions as D
from ppo_jax.core.acting import normalized
from ppo_jax.core.advantage_histogram import METRIC as ADVANTAGE_HIST
from ppo_jax.core.advantage_modes import AdvantageMode, advantage_mode
from ppo_jax.core.advantages import normalize
from ppo_jax.core.config import PPOConfig, is_choice
from ppo_jax.core.environment import AutoReset, State, run_task, sample_task
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.core.networks import Networks, make_networks
from ppo_jax.core.normalization import ReturnScaler, RunningStats, init_return_scaler, init_stats, update_stats
from ppo_jax.core.objectives import SurrogateInputs, clip_fraction, surrogate_loss, value_loss
from ppo_jax.core.packing import Packing
from ppo_jax.core.rollout import Transition, unroll
from ppo_jax.core.scan import scan
from ppo_jax.core.shuffle import permutation

__all__ = ["Hyperparams", "TrainState", "Trainer", "annealed_lr", "learning_rate", "make_train", "make_trainer"]

# Loss metrics that are counts per minibatch, summed rather than averaged (`Trainer._update`).
COUNTED_METRICS = (ADVANTAGE_HIST,)


def updates_per_iteration(config: PPOConfig) -> int:
    """Optimiser steps per iteration: one per minibatch per epoch."""
    return config.epochs * config.minibatches


def annealed_lr(config: PPOConfig, base: Any, done: Any, total: Any) -> Any:
    """The learning rate once `done` of `total` steps of the run are done: `base`, or with
    `config.anneal_lr` base * max(1 - done / total, 0), linear from `base` to 0 over the run.

    The one formula of the rate, for the optimiser (`learning_rate`, counting updates) and for the
    "lr" metric (counting iterations). optax.linear_schedule is not used: it computes
    (base - 0) * (1 - min(done, total) / total) + 0 without the floor at 0, and XLA turns the
    division by a constant into a multiplication by its reciprocal, so its last value can round
    to just below 0 (a rate of -3e-9 for base 0.1 over 3 updates, on the CPU)."""
    if not config.anneal_lr:
        return base
    return base * jnp.maximum(1.0 - done / total, 0.0)


def learning_rate(config: PPOConfig, base: Any) -> optax.Schedule:
    """The optimiser's rate at step `count` (minibatch updates done so far); see `annealed_lr`."""
    total_updates = config.iterations * updates_per_iteration(config)
    return lambda count: annealed_lr(config, base, count, total_updates)


@struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    env_state: State  # batched over the seed's envs: [N, ...]
    obs_stats: RunningStats
    return_scaler: ReturnScaler
    hparams: Hyperparams
    key: jax.Array
    iteration: jax.Array  # iterations done so far (int32)
    last_return: jax.Array  # latest mean episode return (carried while no episode ends)


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pieces of one compiled PPO program; `init`, `run` and `train` are pure functions."""

    config: PPOConfig
    env: Any
    family: D.Family  # the config's
    families: tuple[D.Family, ...]  # the program's (packing.policies): the config's alone, or several
    networks: Networks
    packing: Packing  # the choices its runs may take (one of each: the config's)

    # ---- optimiser ------------------------------------------------------------------------
    def optimizer(self, hp: Hyperparams) -> optax.GradientTransformation:
        if self.networks.value is None:
            return self.clipped(self.part_optimizer(hp, "policy"))
        parts = {part: self.part_optimizer(hp, part) for part in ("policy", "value")}
        return self.clipped(optax.multi_transform(parts, {"policy": "policy", "value": "value"}))

    def part_optimizer(self, hp: Hyperparams, part: str) -> optax.GradientTransformation:
        """The Adam of the policy's ("policy") or the value net's ("value") parameters."""
        config = self.config
        lr = hp.lr if part == "policy" or config.value_lr is None else config.value_lr
        return optax.adam(learning_rate(config, lr), eps=config.adam_eps)

    def clipped(self, tx: optax.GradientTransformation) -> optax.GradientTransformation:
        """`tx` after the config's gradient-norm clip, where it has one."""
        norm = self.config.max_grad_norm
        return tx if norm is None else optax.chain(optax.clip_by_global_norm(norm), tx)

    # ---- state ------------------------------------------------------------------------------
    @staticmethod
    def _init_keys(key: jax.Array) -> jax.Array:
        """`init`'s keys from a seed's: the state's own, the networks', the task's, the envs'."""
        return jax.random.split(key, 4)

    @classmethod
    def task_key(cls, key: jax.Array) -> jax.Array:
        """The key `init(key)` draws the run's task with (`env.sample_task(task_key(key))`), for a
        caller that gives a run its task itself (ppo_jax.study.program_runner's runs of several arm counts)."""
        return cls._init_keys(key)[2]

    def init_params(self, key: jax.Array) -> Any:
        """The network parameters `init(key)` starts from, without the environment: on MJX this
        program has no physics in it and compiles in a fraction of an init's time."""
        return self.networks.init(self._init_keys(key)[1], self.env.observation_size)

    def init(self, key: jax.Array, hparams: Hyperparams | None = None) -> TrainState:
        config, env = self.config, self.env
        hp = Hyperparams.from_config(config) if hparams is None else hparams
        key, net_key, task_key, env_key = self._init_keys(key)
        params = self.networks.init(net_key, env.observation_size)
        task = sample_task(env, task_key)
        env_keys = jax.random.split(env_key, config.envs_per_seed)
        env_state = jax.vmap(lambda k: env.reset(k, task))(env_keys)
        return TrainState(
            params=params,
            opt_state=self.optimizer(hp).init(params),
            env_state=env_state,
            obs_stats=init_stats((env.observation_size,)),
            return_scaler=init_return_scaler(config.envs_per_seed),
            hparams=hp,
            key=key,
            iteration=jnp.zeros((), jnp.int32),
            last_return=jnp.zeros((), jnp.float32),
        )

    # ---- one iteration ----------------------------------------------------------------------
    def _family(self, hp: Hyperparams) -> D.Family | D.Chosen:
        """The run's family: the program's one, fixed at trace time, or the one `hp.policy` names."""
        return D.chosen(self.families, hp.policy)

    @property
    def advantages(self) -> AdvantageMode:
        """Where advantages come from (config.recompute_advantages), fixed at trace time."""
        return advantage_mode(self.config, self.networks)

    def _policy_at(self, policy_params: Any, obs: jax.Array) -> D.Params:
        """The policy's parameters at the observations [..., obs_size]; a state-independent policy's
        once, unbatched: they broadcast against any batch of samples, so its log-probs stay per
        sample while its KLs and entropy are computed once, not once per sample."""
        if self.networks.state_independent:
            obs = obs.reshape(-1, obs.shape[-1])[0]
        return self.networks.policy.apply(policy_params, obs)

    def _one_distribution(self, dist_params: D.Params) -> D.Params:
        """A state-independent policy's per-sample parameters (the rollout's) as the one distribution
        every sample repeats, unbatched as `_policy_at` gives it."""
        shapes = D.union_shapes(self.families)
        return {name: x.reshape((-1,) + tuple(shapes[name]))[0] for name, x in dist_params.items()}

    def _loss(self, params: Any, mb: dict[str, Any], hp: Hyperparams):
        """(loss, metrics) of one minibatch. Every coefficient comes from the run's packed values
        `hp` (clip_eps, kl_beta, entropy_coef, value_coef, value_clip_eps); the config gives only
        what fixes the code (clip_value), and the program the objectives and families it serves."""
        config, family = self.config, self._family(hp)
        new = self._policy_at(params["policy"], mb["obs"])
        log_ratio = family.log_prob(new, mb["sample"]) - mb["log_prob"]
        values = None if self.networks.value is None else self.networks.value.apply(params["value"], mb["obs"])
        advantages, returns, advantage_metrics = self.advantages.targets(params.get("value"), values, mb)
        advantages = self._normalized(advantages, hp)
        inputs = SurrogateInputs(
            log_ratio=log_ratio,
            advantages=advantages,
            kl_old_new=D.kl(family, mb["dist_params"], new),
            kl_new_old=D.kl(family, new, mb["dist_params"]),
        )
        policy_loss = self._surrogate(inputs, hp)
        entropy = jnp.mean(family.entropy(new))
        loss = policy_loss - hp.entropy_coef * entropy
        v_loss = jnp.zeros(())
        if values is not None:
            v_loss = value_loss(values, mb.get("values", values), returns, config.clip_value, hp.value_clip_eps)
            loss = loss + hp.value_coef * v_loss
        aux = {
            "policy_loss": policy_loss,
            "value_loss": v_loss,
            "entropy": entropy,
            "clip_fraction": clip_fraction(log_ratio, hp.clip_eps),
            **advantage_metrics,
        }
        return loss, aux

    def _normalized(self, advantages: jax.Array, hp: Hyperparams) -> jax.Array:
        choices = self.packing.normalize_advantages
        if len(choices) == 1:
            return normalize(advantages) if choices[0] else advantages
        return jnp.where(hp.normalize_advantages, normalize(advantages), advantages)

    def _surrogate(self, inputs: SurrogateInputs, hp: Hyperparams) -> jax.Array:
        objectives = self.packing.objectives
        losses = [surrogate_loss(o, inputs, hp.clip_eps, hp.kl_beta) for o in objectives]
        if len(losses) == 1:
            return losses[0]
        # A select, not lax.switch: under vmap a switch on per-run data becomes one anyway, and
        # the unselected losses get zero cotangents, so each run's gradient is its objective's.
        chosen = [is_choice(hp.objective, "objective", o) for o in objectives[:-1]]
        return jnp.select(chosen, losses[:-1], losses[-1])

    def _update(
        self,
        params,
        opt_state,
        batch: dict[str, Any],
        hp: Hyperparams,
        key: jax.Array,
        shared_old: D.Params | None = None,
    ):
        """`epochs` passes of shuffled minibatch updates; `shared_old` (a state-independent policy's
        one old distribution, which `batch` then leaves out) joins every minibatch unshuffled."""
        config = self.config
        tx = self.optimizer(hp)
        size = jax.tree_util.tree_leaves(batch)[0].shape[0]  # samples, or unrolls

        def minibatch_step(carry, mb):
            params, opt_state = carry
            if shared_old is not None:
                mb = {**mb, "dist_params": shared_old}
            (loss, aux), grads = jax.value_and_grad(self._loss, has_aux=True)(params, mb, hp)
            updates, opt_state = tx.update(grads, opt_state, params)
            params = optax.apply_updates(params, updates)
            return (params, opt_state), dict(aux, loss=loss, grad_norm=optax.tree.norm(grads))

        def epoch(carry, epoch_key):
            order = permutation(epoch_key, size)
            shuffled = jax.tree_util.tree_map(
                lambda x: x[order].reshape((config.minibatches, size // config.minibatches) + x.shape[1:]), batch
            )
            return scan(minibatch_step, carry, shuffled)

        (params, opt_state), aux = scan(epoch, (params, opt_state), jax.random.split(key, config.epochs))
        # Per-minibatch advantage counts ([epochs, minibatches, bins]) add up over the first epoch,
        # which counts each sample once; every other metric is the mean over the updates.
        counted = {name: jnp.sum(aux.pop(name)[0], axis=0) for name in COUNTED_METRICS if name in aux}
        return params, opt_state, {**jax.tree_util.tree_map(jnp.mean, aux), **counted}

    def rollout(self, state: TrainState, key: jax.Array) -> tuple[State, ReturnScaler, Transition]:
        """One unroll of the seed's envs from `state` under its policy (ppo_jax.core.rollout.unroll):
        the envs' next state, the return scaler's, and the transitions [T, N]."""
        return unroll(
            self.config,
            self.env,
            self._family(state.hparams),
            self.networks.policy.apply,
            state.params["policy"],
            state.env_state,
            state.obs_stats,
            state.return_scaler,
            key,
            state.hparams,
            self.packing.reward_scalings,
        )

    def _iteration(self, state: TrainState, _: Any) -> tuple[TrainState, dict[str, jax.Array]]:
        config, family = self.config, self._family(state.hparams)
        key, unroll_key, update_key = jax.random.split(state.key, 3)
        params, hp = state.params, state.hparams

        env_state, scaler, tr = self.rollout(state, unroll_key)
        obs_stats, tr = self.merged_stats(state.obs_stats, tr)
        batch, advantage_metrics = self.advantages.batch(params.get("value"), tr)
        batch, shared_old = self.shared_old(batch)
        old_dist = batch["dist_params"] if shared_old is None else shared_old
        new_params, opt_state, losses = self._update(params, state.opt_state, batch, hp, update_key, shared_old)
        losses.update(advantage_metrics)  # the mode's metrics come from the batch or from the losses

        new_dist = self._policy_at(new_params["policy"], batch["obs"])
        episodes = jnp.sum(tr.done)
        mean_return = jnp.where(
            episodes > 0, jnp.sum(tr.completed_return) / jnp.maximum(episodes, 1), state.last_return
        )
        metrics = {
            "episode_return": mean_return,
            "episodes": episodes.astype(jnp.int32),
            "reward": jnp.mean(tr.raw_reward),
            **losses,
            "kl_old_new": jnp.mean(D.kl(family, old_dist, new_dist)),
            "kl_new_old": jnp.mean(D.kl(family, new_dist, old_dist)),
            # The policy's rate after this iteration's updates (what the next one starts at).
            "lr": annealed_lr(config, hp.lr, state.iteration + 1, config.iterations),
        }
        if config.network == "tabular":
            metrics.update(self.policy_diagnostics(new_params["policy"], env_state, hp))

        new_state = TrainState(
            params=new_params,
            opt_state=opt_state,
            env_state=env_state,
            obs_stats=obs_stats,
            return_scaler=scaler,
            hparams=hp,
            key=key,
            iteration=state.iteration + 1,
            last_return=mean_return,
        )
        return new_state, metrics

    def merged_stats(self, obs_stats: RunningStats, tr: Transition) -> tuple[RunningStats, Transition]:
        """The running statistics with the rollout's observations merged in, and the transitions the
        update trains on: as the rollout normalised them, or under "before-sgd" normalised again with
        the merged statistics (the log-probs and dist params stay the rollout's, as Brax's)."""
        config = self.config
        if not config.normalize_observations:
            return obs_stats, tr
        obs_stats = update_stats(obs_stats, tr.raw_obs)
        if config.trains_on_merged_stats:
            tr = tr._replace(
                obs=normalized(config, obs_stats, tr.raw_obs), next_obs=normalized(config, obs_stats, tr.next_obs)
            )
        return obs_stats, tr

    def shared_old(self, batch: dict[str, Any]) -> tuple[dict[str, Any], D.Params | None]:
        """The update's batch and, for a state-independent policy, its one old distribution, which the
        batch then leaves out (one copy, not one per sample to shuffle); else (batch, None)."""
        if not self.networks.state_independent:
            return batch, None
        rest = {name: x for name, x in batch.items() if name != "dist_params"}
        return rest, self._one_distribution(batch["dist_params"])

    def policy_diagnostics(self, policy_params: Any, env_state: State, hp: Hyperparams) -> dict[str, jax.Array]:
        """The tabular policy's own parameters (what the paper plots for bandits) and its family's
        summary; with several families every family's, a summary they share (policy_mean) the
        run's family's."""
        dist = self.networks.policy.apply(policy_params, env_state.obs[0])
        out = {f"policy/{name}": value for name, value in dist.items()}
        if isinstance(self.family, D.Softmax):  # never packed: a discrete space has no other family
            if hasattr(self.env, "policy_metrics"):  # optional (ppo_jax.core.environment.Env)
                out.update(self.env.policy_metrics(run_task(env_state), self.family.probs(dist)))
            return out
        each = [_summary(f, dist) for f in self.families]
        for name in dict.fromkeys(n for summary in each for n in summary):
            having = [(f, summary[name]) for f, summary in zip(self.families, each, strict=True) if name in summary]
            families, values = tuple(f for f, _ in having), [value for _, value in having]
            out[name] = D.Chosen(families, hp.policy).select(values) if len(values) > 1 else values[0]
        return out

    # ---- a packed program's runs of one family, as that family's program alone ------------------
    def own_state(self, state: TrainState, policy: str) -> TrainState:
        """`state` (of runs of family `policy`; any leading axes) as a program of that family alone
        holds it: the other families' heads and their optimiser moments left out."""
        if len(self.families) == 1:
            return state
        alone = make_networks(self.config, self.families[self.packing.policies.index(policy)])

        def layout(key: jax.Array) -> tuple[Any, Any]:
            params = alone.init(key, self.env.observation_size)
            return params, self.optimizer(Hyperparams.from_config(self.config)).init(params)

        params, opt_state = jax.eval_shape(layout, jax.random.key(0))
        return state.replace(params=_at_paths(state.params, params), opt_state=_at_paths(state.opt_state, opt_state))

    def own_metrics(self, metrics: dict[str, Any], policy: str) -> dict[str, Any]:
        """`metrics` (of runs of family `policy`) without the other families' tabular diagnostics,
        which a program of that family alone does not report."""
        if len(self.families) == 1 or self.config.network != "tabular":
            return metrics

        def names(family: D.Family) -> set[str]:
            dist = {name: jax.ShapeDtypeStruct(shape, jnp.float32) for name, shape in family.param_shapes().items()}
            return {f"policy/{name}" for name in dist} | set(jax.eval_shape(lambda d: _summary(family, d), dist))

        own = names(self.families[self.packing.policies.index(policy)])
        foreign = set().union(*(names(f) for f in self.families)) - own
        return {name: value for name, value in metrics.items() if name not in foreign}

    # ---- the loop -----------------------------------------------------------------------------
    def run(self, state: TrainState, num_iterations: int) -> tuple[TrainState, dict[str, jax.Array]]:
        """Advances `state` by `num_iterations` (static) iterations; metrics are [num_iterations]."""
        # Always a real loop (even of one step), so that every chunk length runs the same compiled
        # iteration body and results stay bit-identical whatever the chunking.
        return jax.lax.scan(self._iteration, state, None, length=num_iterations)

    def train(self, key: jax.Array, hparams: Hyperparams | None = None) -> tuple[TrainState, dict[str, jax.Array]]:
        """The whole run: `config.iterations` iterations from `init(key, hparams)`."""
        return self.run(self.init(key, hparams), self.config.iterations)


def _summary(family: D.Family, dist: D.Params) -> dict[str, jax.Array]:
    """A tabular Gaussian's or Beta's mean and spread, from its parameters (first action dimension)."""
    if isinstance(family, D.Gaussian):
        return {"policy_mean": dist["loc"][0], "policy_std": family.stddev(dist)[0]}
    if isinstance(family, D.Beta):
        alpha, beta = family.concentrations(dist)
        return {"policy_alpha": alpha[0], "policy_beta": beta[0], "policy_mean": family.deterministic(dist)[0]}
    return {}


def _at_paths(tree: Any, like: Any) -> Any:
    """The leaves of `tree` at the paths of `like`, in `like`'s structure: `like`'s part of a
    `tree` that holds more (a union of families' parameters, and their optimiser moments)."""
    leaves = dict(jax.tree_util.tree_flatten_with_path(tree)[0])
    paths, structure = jax.tree_util.tree_flatten_with_path(like)
    return jax.tree_util.tree_unflatten(structure, [leaves[path] for path, _ in paths])


def make_trainer(config: PPOConfig, env: Any, packing: Packing | None = None) -> Trainer:
    """Validates `config` against `env` (ConfigError before anything is traced) and builds a Trainer
    for the choices of `packing` (default: the config's own; a packed program's from
    `Packing.of(configs)`, whose configs share `config`'s ppo_jax.core.packing.program_key)."""
    config.validate()
    family = D.make_family(config, env.action_space)
    limit = config.max_episode_steps or getattr(env, "max_episode_steps", None)
    env = env if isinstance(env, AutoReset) else AutoReset(env, limit, config.reset_mode)
    packing = Packing.of([config]) if packing is None else packing
    families = D.make_families(config, env.action_space, packing.policies)
    return Trainer(config, env, family, families, make_networks(config, families), packing)


def make_train(config: PPOConfig, env: Any):
    """`train(key, hparams=None) -> (final TrainState, metrics)`, pure and jit-able;
    `jax.vmap(train)(keys)` runs one seed per key in one program."""
    return make_trainer(config, env).train
