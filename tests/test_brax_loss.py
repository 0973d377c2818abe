"""The Brax preset's minibatch loss is Brax's PPO loss: the same value and gradient on the same data.

`brax.training.agents.ppo.losses.compute_ppo_loss` (Brax's networks, Brax's estimator, its
clipped surrogate, value loss and advantage normalisation) against `Trainer._loss` under
`--preset brax`, with the same weights copied into both (Brax's policy MLP ends in one layer of 2d
outputs, loc and scale; ours in two heads of d) and the same minibatch of unrolls with
terminations and truncations. The entropy term is compared apart: Brax estimates the tanh
Jacobian's expectation from one sample per state, ours by Gauss-Hermite quadrature, so the two
agree in expectation (checked against the mean of many of Brax's samples), not sample by sample.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training import types as brax_types
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from ppo_jax.core.config import PRESETS, PPOConfig
from ppo_jax.core.environment import Box
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.core.train import make_trainer

B, L, OBS, ACT = 16, 5, 7, 3  # unrolls in the minibatch, unroll length, observation and action sizes
# float32 on both sides, summed in other orders (Brax's loss is time-major, ours batch-major).
TOLERANCE = dict(rtol=2e-5, atol=2e-6)

pytestmark = pytest.mark.slow  # compiles Brax's loss and ours with the preset's 256 x 5 value net: about a minute


class _Env:
    """The little of an env that `make_trainer` reads: its spaces and episode limit."""

    observation_size = OBS
    action_space = Box((-1.0,) * ACT, (1.0,) * ACT)
    max_episode_steps = 1000


def _trainer(**changes):
    config = PPOConfig(**PRESETS["brax"]).replace(num_envs=B, batch_size=B * L, minibatches=1, **changes)
    return make_trainer(config, _Env())


def _brax_networks(config):
    return ppo_networks.make_ppo_networks(
        OBS,
        ACT,
        policy_hidden_layer_sizes=config.hidden_sizes,
        value_hidden_layer_sizes=config.value_hidden_sizes,
    )


def _to_brax(params):
    """Our parameters as Brax's PPONetworkParams: the same layers, our two policy heads as its one."""
    policy, value = params["policy"]["params"], params["value"]["params"]
    torso = policy["MLP_0"]
    brax_policy = {f"hidden_{i}": torso[f"Dense_{i}"] for i in range(len(torso))}
    brax_policy[f"hidden_{len(torso)}"] = jax.tree_util.tree_map(
        lambda loc, scale: jnp.concatenate([loc, scale], axis=-1), policy["loc"], policy["scale_raw"]
    )
    value_torso = value["MLP_0"]
    brax_value = {f"hidden_{i}": value_torso[f"Dense_{i}"] for i in range(len(value_torso))}
    brax_value[f"hidden_{len(value_torso)}"] = value["Dense_0"]
    return ppo_losses.PPONetworkParams(policy={"params": brax_policy}, value={"params": brax_value})


def _from_brax(grads, like):
    """Brax's gradient in the layout of our parameters `like` (the inverse of `_to_brax`)."""
    policy, value = grads.policy["params"], grads.value["params"]
    n, m = len(like["policy"]["params"]["MLP_0"]), len(like["value"]["params"]["MLP_0"])
    head = policy[f"hidden_{n}"]
    return {
        "policy": {
            "params": {
                "MLP_0": {f"Dense_{i}": policy[f"hidden_{i}"] for i in range(n)},
                "loc": jax.tree_util.tree_map(lambda x: x[..., :ACT], head),
                "scale_raw": jax.tree_util.tree_map(lambda x: x[..., ACT:], head),
            }
        },
        "value": {
            "params": {"MLP_0": {f"Dense_{i}": value[f"hidden_{i}"] for i in range(m)}, "Dense_0": value[f"hidden_{m}"]}
        },
    }


def _minibatch(trainer, params, seed):
    """A minibatch of B unrolls as the Brax preset's batch holds them, and the same as Brax's Transition
    ([B, L] leading axes): samples from an older policy (perturbed weights), episode ends of both kinds."""
    rng = np.random.default_rng(seed)
    terminated = rng.random((B, L)) < 0.1
    truncated = (rng.random((B, L)) < 0.1) & ~terminated
    obs = rng.normal(size=(B, L, OBS)).astype(np.float32)
    next_obs = rng.normal(size=(B, L, OBS)).astype(np.float32)
    reward = rng.normal(size=(B, L)).astype(np.float32)
    old = jax.tree_util.tree_map(lambda x: x + 0.05 * jnp.asarray(rng.normal(size=x.shape), x.dtype), params)
    old_dist = trainer.networks.policy.apply(old["policy"], jnp.asarray(obs))
    sample = trainer.family.sample(old_dist, jax.random.PRNGKey(seed))
    log_prob = trainer.family.log_prob(old_dist, sample)
    ours = {
        "obs": jnp.asarray(obs),
        "sample": sample,
        "log_prob": log_prob,
        "dist_params": old_dist,
        "reward": jnp.asarray(reward),
        "terminated": jnp.asarray(terminated),
        "truncated": jnp.asarray(truncated),
        "bootstrap_obs": jnp.asarray(next_obs[:, -1]),
    }
    done = (terminated | truncated).astype(np.float32)
    brax = brax_types.Transition(
        observation=jnp.asarray(obs),
        action=jnp.tanh(sample),
        reward=jnp.asarray(reward),
        discount=jnp.asarray(1.0 - done),
        next_observation=jnp.asarray(next_obs),
        extras={
            "state_extras": {"truncation": jnp.asarray(truncated, jnp.float32)},
            "policy_extras": {
                "raw_action": sample,
                "log_prob": log_prob,
                "distribution_params": jnp.concatenate([old_dist["loc"], old_dist["scale_raw"]], axis=-1),
            },
        },
    )
    return ours, brax


def _brax_loss(trainer, brax_params, data, key, entropy_cost):
    config = trainer.config
    loss, _ = ppo_losses.compute_ppo_loss(
        brax_params,
        None,  # identity preprocessing: the minibatch's observations are normalised already, as ours are
        data,
        key,
        _brax_networks(config),
        entropy_cost=entropy_cost,
        discounting=config.gamma,
        reward_scaling=1.0,  # ours scales in the rollout: the minibatch's rewards are scaled already
        gae_lambda=config.gae_lambda,
        clipping_epsilon=config.clip_eps,
        normalize_advantage=config.normalize_advantages,
        vf_coefficient=config.value_coef,
    )
    return loss


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_loss_and_gradient_equal_braxs_without_the_entropy_term(seed):
    trainer = _trainer()
    params = trainer.init_params(jax.random.PRNGKey(seed))
    ours_mb, brax_data = _minibatch(trainer, params, seed)
    hp = Hyperparams.from_config(trainer.config, entropy_coef=0.0)

    # Jitted, as in training (and one compile each instead of op-by-op dispatch).
    (loss, aux), grads = jax.jit(jax.value_and_grad(trainer._loss, has_aux=True))(params, ours_mb, hp)
    brax_loss, brax_grads = jax.jit(
        jax.value_and_grad(lambda p: _brax_loss(trainer, _to_brax(p), brax_data, jax.random.PRNGKey(0), 0.0))
    )(params)

    np.testing.assert_allclose(loss, brax_loss, **TOLERANCE)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, **TOLERANCE), grads, brax_grads)
    # The two layouts map both ways: Brax's gradient taken in its own layout, mapped back by
    # `_from_brax`, is the same gradient.
    direct = jax.jit(jax.grad(lambda bp: _brax_loss(trainer, bp, brax_data, jax.random.PRNGKey(0), 0.0)))(
        _to_brax(params)
    )
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_allclose(a, b, **TOLERANCE), grads, _from_brax(direct, params)
    )
    assert 0.0 < aux["clip_fraction"] < 1.0  # some ratios outside [1 - eps, 1 + eps]: the clip is exercised


def test_the_loss_tells_a_wrong_estimator_apart():
    """The comparison can fail: with GAE instead of Brax's estimator the losses differ."""
    trainer = _trainer(advantage_estimator="gae")
    params = trainer.init_params(jax.random.PRNGKey(0))
    ours_mb, brax_data = _minibatch(trainer, params, 0)
    # GAE reads V(next_obs) at every step: give it the observations Brax's estimator reads there
    # (the next step's, the bootstrap one at the end), so that only the estimator differs.
    next_obs = jnp.concatenate([ours_mb["obs"][:, 1:], ours_mb["bootstrap_obs"][:, None]], axis=1)
    ours_mb = dict(ours_mb, next_obs=next_obs)
    hp = Hyperparams.from_config(trainer.config, entropy_coef=0.0)
    loss, _ = jax.jit(trainer._loss)(params, ours_mb, hp)
    brax_loss = jax.jit(lambda p: _brax_loss(trainer, _to_brax(p), brax_data, jax.random.PRNGKey(0), 0.0))(params)
    assert abs(float(loss) - float(brax_loss)) > 1e-3


def test_entropy_term_is_the_expectation_of_braxs_sampled_one():
    """Brax's entropy bonus at one reparameterised sample per state, averaged over 4096 keys, against
    ours (quadrature): equal within 5 standard errors, in value and in gradient. Brax leaves out the
    constant sum of log((r - l) / 2), 0 on [-1, 1]."""
    trainer = _trainer()
    params = trainer.init_params(jax.random.PRNGKey(3))
    ours_mb, brax_data = _minibatch(trainer, params, 3)
    networks = _brax_networks(trainer.config)
    keys = jax.random.split(jax.random.PRNGKey(1), 4096)

    def brax_entropy(p, key):
        logits = networks.policy_network.apply(None, _to_brax(p).policy, brax_data.observation)
        return jnp.mean(networks.parametric_action_distribution.entropy(logits, key))

    def ours(p):
        return jnp.mean(trainer.family.entropy(trainer.networks.policy.apply(p["policy"], ours_mb["obs"])))

    values, grads = jax.jit(jax.vmap(jax.value_and_grad(brax_entropy), in_axes=(None, 0)))(params, keys)
    value, grad = jax.jit(jax.value_and_grad(ours))(params)
    error = np.std(values) / np.sqrt(len(keys))
    assert abs(float(value) - float(np.mean(values))) < 5 * error
    head = grad["policy"]["params"]["loc"]["bias"]  # d entropy / d loc: the Jacobian term alone moves it
    sampled = grads["policy"]["params"]["loc"]["bias"]
    sampled_error = float(np.max(np.std(sampled, axis=0))) / np.sqrt(len(keys))
    np.testing.assert_allclose(head, np.mean(sampled, axis=0), atol=5 * sampled_error)
