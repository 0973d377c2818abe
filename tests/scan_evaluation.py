"""The evaluation without its early stop, a scan over the whole episode limit: the tests' reference."""

import jax
import jax.numpy as jnp


def scan_over_the_limit(config, env, num_envs, deterministic, steps):
    """The evaluation as a scan over every step of the episode limit, each env stepped on after its
    end with its rewards masked: what `make_evaluate` must report, at any cost."""
    from ppo_jax.core import distributions as D
    from ppo_jax.core.acting import act
    from ppo_jax.core.networks import make_networks

    family = D.make_family(config, env.action_space)
    apply = make_networks(config, family).policy.apply

    def evaluate(params, stats, task, key):
        reset_key, act_key = jax.random.split(key)
        states = jax.vmap(lambda k: env.reset(k, task))(jax.random.split(reset_key, num_envs))

        def step(carry, step_key):
            state, total, length, alive = carry
            after = jax.vmap(env.step)(
                state, act(config, family, apply, params, stats, state.obs, step_key, deterministic)
            )
            total = total + jnp.where(alive, after.reward, 0.0)
            length = length + alive.astype(jnp.int32)
            return (after, total, length, alive & ~after.terminated & ~after.truncated), None

        zeros = jnp.zeros(num_envs, jnp.float32)
        carry = (states, zeros, jnp.zeros(num_envs, jnp.int32), jnp.ones(num_envs, bool))
        (_, total, length, _), _ = jax.lax.scan(step, carry, jax.random.split(act_key, steps))
        return {"episode_return": total, "episode_length": length}

    return evaluate
