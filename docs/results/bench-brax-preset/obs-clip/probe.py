"""How often a clip of the z-scored observation at +-10 binds on Humanoid, and where the std's floor matters.

128 envs (`envs.make("humanoid")`, Brax's env on MJX) from their resets, 40 steps of uniformly random
actions, no auto-reset (an env that falls keeps stepping). Statistics (float64) from the first 15 steps
of every env; z-scores of steps 15 to 39 under them, with ours (sqrt(var + 1e-8)) and Brax's
(sqrt(var) clipped to [1e-6, 1e6]) std. Run: `python docs/results/bench-brax-preset/obs-clip/probe.py`.
"""

import jax
import jax.numpy as jnp
import numpy as np

import envs

N, T, FIT = 128, 40, 15
env = envs.make("humanoid")
low, high = jnp.asarray(env.action_space.low), jnp.asarray(env.action_space.high)


@jax.jit
def rollout(keys, key):
    def step(state, k):
        action = jax.random.uniform(k, (N,) + low.shape, minval=low, maxval=high)
        state = jax.vmap(env.step)(state, action)
        return state, (state.obs, state.done)

    _, out = jax.lax.scan(step, jax.vmap(env.reset)(keys), jax.random.split(key, T))
    return out


obs, done = rollout(jax.random.split(jax.random.key(0), N), jax.random.key(1))
obs, done = np.asarray(obs, np.float64), np.asarray(done)
first_done = np.where(done.any(0), done.argmax(0), T)
print(
    f"{N} envs x {T} steps, obs dim {obs.shape[-1]}; step of the first termination: median {np.median(first_done):.0f}"
)
fit, later = obs[:FIT].reshape(-1, obs.shape[-1]), obs[FIT:].reshape(-1, obs.shape[-1])
mean, std = fit.mean(0), fit.std(0)
ours, brax = np.sqrt(std**2 + 1e-8), np.clip(std, 1e-6, 1e6)
tiny, small = (std > 0) & (std < 1e-4), (std >= 1e-4) & (std < 1e-2)
print(f"features: std 0: {(std == 0).sum()}, (0, 1e-4): {tiny.sum()}, [1e-4, 1e-2): {small.sum()}")
varying = std > 0
print(f"largest ratio of the two stds over the varying features: {np.max(ours[varying] / brax[varying]):.5f}")
z = (later - mean) / ours
beyond, largest = np.mean(np.abs(z[:, varying]) > 10), np.abs(z[:, varying]).max()
print(f"entries of steps {FIT}-{T - 1} beyond +-10 (ours, unclipped): {beyond:.4f}; max |z| {largest:.1f}")
