"""CPU probe for docs/mujoco.md, "Solver caps": MJX step time and trajectory agreement, per task,
brax's solver settings against caps of 2 iterations and 8 line-search steps.

    PYTHONPATH=. PPO_JAX_CACHE=0 python docs/results/mujoco-appendix-cost/solver_cpu.py TASK,TASK,.. OUT.json

64 envs from reset, 100 steps of the same uniform random actions in the action box under both
settings (a jit of a scan of the vmapped step). Per setting: the compile, the median of 3 runs
and the share of terminated steps; for the caps, against brax's settings up to each env's first
termination under them (after it an env steps its terminal state, which training never sees): the
largest observation difference, the mean absolute reward difference beside the mean reward, and
the first step whose observations differ by more than 1e-5 (100: none).
"""

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from ppo_jax.run.runtime import configure_runtime

ENVS, STEPS = 64, 100
CAPS = {"solver_iterations": 2, "ls_iterations": 8}


def rollout_of(env):
    low, high = jnp.asarray(env.action_space.low), jnp.asarray(env.action_space.high)

    def rollout(key):
        states = jax.vmap(env.reset)(jax.random.split(key, ENVS))

        def step(state, step_key):
            action = jax.random.uniform(step_key, (ENVS, low.shape[0]), minval=low, maxval=high)
            after = jax.vmap(env.step)(state, action)
            return after, (after.obs, after.reward, after.terminated)

        return jax.lax.scan(step, states, jax.random.split(jax.random.key(1), STEPS))[1]

    return jax.jit(rollout)


def measure(env):
    rollout = rollout_of(env)
    begin = time.perf_counter()
    jax.block_until_ready(rollout(jax.random.key(0)))
    compiled = time.perf_counter() - begin
    times = []
    for _ in range(3):
        begin = time.perf_counter()
        trajectory = jax.block_until_ready(rollout(jax.random.key(0)))
        times.append(time.perf_counter() - begin)
    obs, reward, terminated = (np.asarray(x) for x in trajectory)
    row = {"compile_s": compiled, "run_s": float(np.median(times)), "terminated_share": float(terminated.mean())}
    return row, (obs, reward, terminated)


def main(tasks, out):
    configure_runtime()
    results = {}
    for task in tasks:
        brax_row, (obs, reward, terminated) = measure(envs.make(task))
        capped_row, (obs_c, reward_c, _) = measure(envs.make(task, **CAPS))
        alive = np.cumsum(terminated, axis=0) == 0
        difference = np.abs(obs_c - obs).max(axis=-1)
        capped_row.update(
            max_obs_diff_alive=float(np.where(alive, difference, 0).max()),
            mean_abs_reward_diff_alive=float(np.abs(reward_c - reward)[alive].mean()),
            reward_scale=float(np.abs(reward)[alive].mean()),
            steps_identical=int(np.argmax(difference.max(axis=1) > 1e-5)) if (difference > 1e-5).any() else STEPS,
        )
        results[task] = {"None": brax_row, "(2, 8)": capped_row}
        print(task, results[task], flush=True)
    with open(out, "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1].split(","), sys.argv[2])
