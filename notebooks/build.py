"""Writes the notebooks in this folder from the cells below (python notebooks/build.py), unexecuted.

Each notebook's first cell reads PPO_JAX_QUICK=1 (what the tests set) and then runs on a tiny
budget; PPO_JAX_NOTEBOOK_OUT names the folder a notebook writes its results to.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
SETUP = """import os, sys, pathlib
# Run from the repository root whether the notebook is opened from notebooks/ or from the root.
ROOT = pathlib.Path.cwd() if (pathlib.Path.cwd() / "ppo_jax").is_dir() else pathlib.Path.cwd().parent
sys.path.insert(0, str(ROOT))
QUICK = os.environ.get("PPO_JAX_QUICK") == "1"
OUT = pathlib.Path(os.environ.get("PPO_JAX_NOTEBOOK_OUT", ROOT / "runs" / "notebooks"))
%matplotlib inline"""

FAILURE_MODES = [
    new_markdown_cell("# Failure modes, interactively\n\nPick an objective, a policy, the reward noise and the "
                      "action bounds of the single-peak bandit (reward 1 on (-1.0, -0.8)), train 20 seeds in one "
                      "vmapped program and watch the policy move: its probability mass over iterations for one "
                      "seed, and the mean reward over seeds. Runs on a CPU in well under a minute."),
    new_code_cell(SETUP),
    new_code_cell("""# Change these and re-run the cells below.
OBJECTIVE = "clip"        # clip, kl-forward, kl-reverse, none
POLICY = "gaussian"       # gaussian, beta, discretized
NOISE = 0.1               # reward noise std
LOW, HIGH = -1.5, 1.5     # action bounds (Beta and discretized live inside them; Gaussian actions are clipped)
SEEDS = 5 if QUICK else 20
ITERATIONS = 30 if QUICK else 100"""),
    new_code_cell("""import numpy as np
import envs, ppo_jax
from ppo_jax.run.runner import configure_runtime, run_seeds

configure_runtime()
env = envs.make("single-peak", noise=NOISE, low=LOW, high=HIGH)
config = envs.get_spec("single-peak").default_config().replace(objective=OBJECTIVE, policy=POLICY,
                                                                 iterations=ITERATIONS)
result = run_seeds(config, env, range(SEEDS))
reward = result.metrics["reward"]
print(f"{OBJECTIVE} / {POLICY}: final mean reward {reward[:, -1].mean():.3f} over {SEEDS} seeds "
      f"(compile {result.compile_seconds:.1f} s, run {result.run_seconds:.1f} s)")"""),
    new_code_cell("""from experiments.bandit_plots import band, heatmap, heatmap_label, mass_over_iterations, pyplot

plt = pyplot()
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
mass = mass_over_iterations(result.metrics, 0, POLICY, config, LOW, HIGH)
image = heatmap(axes[0], mass, LOW, HIGH, f"{POLICY} / {OBJECTIVE}, seed 0", peaks=(env.peak_low, env.peak_high))
fig.colorbar(image, ax=axes[0], label=heatmap_label(LOW, HIGH))
band(axes[1], np.arange(1, reward.shape[1] + 1), reward, f"{OBJECTIVE} / {POLICY}")
axes[1].set(xlabel="PPO iteration", ylabel="mean reward of the batch", ylim=(-0.05, 1.1), title="mean and 95% CI over seeds")
axes[1].legend(frameon=False)
fig.tight_layout()
assert np.isfinite(reward).all()"""),
]

MJX_TRAINING = [
    new_markdown_cell("# Beta vs Gaussian on an MJX task\n\nTrains a Beta and a Gaussian policy (clip, the paper's "
                      "preset: 1M steps, 10 seeds vmapped) on one MuJoCo task through `ppo-jax experiment "
                      "beta-vs-gaussian`, then plots both return curves with 95% bands. Meant for a GPU; with "
                      "PPO_JAX_QUICK=1 it runs the experiment's `--quick` plumbing check (a tiny inverted "
                      "pendulum) instead, which a CPU compiles in about a minute per policy."),
    new_code_cell(SETUP),
    new_code_cell("""TASK = "inverted-pendulum" if QUICK else "hopper"
ARGS = ["beta-vs-gaussian", "--tasks", TASK, "--out", str(OUT / "mjx_training"), "--no-figures"]
ARGS += ["--quick"] if QUICK else ["--seeds", "10"]"""),
    new_code_cell("""import subprocess

# As a command in a process of its own (what one would paste in a shell): the kernel stays
# responsive during the long run.
run = subprocess.run([sys.executable, "-m", "ppo_jax.cli.main", "experiment", *ARGS], cwd=ROOT,
                     capture_output=True, text=True)
print(run.stdout[-3000:])
assert run.returncode == 0, run.stderr[-3000:]"""),
    new_code_cell("""import numpy as np
from experiments import beta_vs_gaussian
from experiments.sweep import load_sweep
from experiments.bandit_plots import POLICY_COLORS, band, pyplot

result = load_sweep(OUT / "mjx_training")
plt = pyplot()
fig, ax = plt.subplots(figsize=(6, 3.8))
for c in result.sweep.configurations:
    returns = result.metrics[c.name]["episode_return"]
    steps = np.arange(1, returns.shape[1] + 1) * c.config.batch_size
    band(ax, steps, returns, c.labels["policy"], POLICY_COLORS[c.labels["policy"]])
ax.set(xlabel="environment steps per seed", ylabel="mean episode return", title=f"{TASK}: Beta vs Gaussian (clip)")
ax.legend(frameon=False)
fig.tight_layout()
assert {c.labels["policy"] for c in result.sweep.configurations} == {"beta", "gaussian"}"""),
]

THROUGHPUT = [
    new_markdown_cell("# Throughput: environment steps per second against seeds and environments\n\n"
                      "Every seed of a configuration runs in one vmapped program, and each seed steps its own "
                      "batch of environments. This measures the steps per second of all seeds together "
                      "(compilation excluded) as both grow, on whatever device JAX finds. Set ENV to an MJX task "
                      "on a GPU."),
    new_code_cell(SETUP),
    new_code_cell("""ENV = "discrete-bandit"
SEEDS = [1, 8] if QUICK else [1, 4, 16, 64, 256]
ENVS = [32] if QUICK else [32, 128, 512]   # environments per seed (one step each per iteration for a bandit)
ITERATIONS = 5 if QUICK else 20"""),
    new_code_cell("""import envs
from ppo_jax.run.runner import configure_runtime, run_seeds

configure_runtime()
env = envs.make(ENV)
base = envs.get_spec(ENV).default_config().replace(iterations=ITERATIONS, minibatches=1)
rows = []
for n_envs in ENVS:
    for seeds in SEEDS:
        r = run_seeds(base.replace(batch_size=n_envs), env, range(seeds))
        rows.append((n_envs, seeds, r.steps_per_second, r.compile_seconds))
        print(f"{n_envs:>5} envs x {seeds:>4} seeds: {r.steps_per_second:>12,.0f} steps/s (compile {r.compile_seconds:.1f} s)")"""),
    new_code_cell("""from experiments.bandit_plots import pyplot
from ppo_jax.run.runner import device_description

plt = pyplot()
fig, ax = plt.subplots(figsize=(6, 3.8))
for n_envs in ENVS:
    points = [(s, sps) for e, s, sps, _ in rows if e == n_envs]
    ax.plot(*zip(*points), marker="o", label=f"{n_envs} envs per seed")
ax.set(xscale="log", yscale="log", xlabel="seeds (vmapped in one program)", ylabel="environment steps per second",
       title=f"{ENV} on {device_description()}")
ax.legend(frameon=False)
fig.tight_layout()
assert all(sps > 0 for *_, sps, _ in rows)"""),
]


def main() -> None:
    for name, cells in (("failure_modes", FAILURE_MODES), ("mjx_training", MJX_TRAINING), ("throughput", THROUGHPUT)):
        for i, cell in enumerate(cells):
            cell.id = f"{name}-{i}"   # stable ids: a rebuild changes only the cells that changed
        notebook = new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                                      "language": "python"}})
        nbformat.write(notebook, HERE / f"{name}.ipynb")


if __name__ == "__main__":
    main()
