"""Writes the notebooks in this folder from the cells below and, with --execute, runs them and saves their outputs.

    python notebooks/build.py                       # writes the notebooks, without outputs
    python notebooks/build.py --execute             # writes them, runs each top to bottom, saves it with its outputs
    python notebooks/build.py --execute throughput  # only the notebooks named
    python notebooks/build.py --execute --quick     # the tests' tiny budget (a check, not outputs to commit)

The committed notebooks carry their outputs, so that a code host shows their figures without running
them; --execute writes into each notebook's first cell the run that produced them (date, machine, jax
version, budget, time taken). Notebooks whose full budget is a GPU job (`gpu_job`) run their quick
budget when JAX finds no GPU, and say so there. Each notebook's setup cell reads PPO_JAX_QUICK=1 (the
quick budget: what the tests run, tests/test_notebooks.py) and PPO_JAX_NOTEBOOK_OUT (the folder its
results go to; default `runs/` in the working folder, which git ignores).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
SETUP = """import os, pathlib
QUICK = os.environ.get("PPO_JAX_QUICK") == "1"   # the tests' tiny budget
OUT = pathlib.Path(os.environ.get("PPO_JAX_NOTEBOOK_OUT", "runs"))   # where results are written
DPI = 90   # figures are saved in the notebook as PNG: at this resolution each is tens of kB
# Registers the PNG display of figures. The plotting helpers draw with Agg (files only), so each
# plotting cell shows its figure with display(fig).
%matplotlib inline"""


@dataclasses.dataclass(frozen=True)
class Notebook:
    name: str
    title: str
    about: str  # markdown: what the notebook does
    cells: tuple  # the cells after the setup cell
    full_budget: str  # what the full budget runs, and the quick one (PPO_JAX_QUICK=1)
    quick_budget: str
    gpu_job: bool = False  # the full budget is meant for a GPU


FAILURE_MODES = Notebook(
    "failure_modes",
    "Failure modes, interactively",
    "Pick an objective, a policy, the reward noise and the action bounds of the single-peak bandit (reward 1 on "
    "(-1.0, -0.8)), train the seeds in one vmapped program and watch the policy move: its probability mass over "
    "iterations for one seed, and the mean reward over seeds.",
    (
        new_code_cell("""# Change these and re-run the cells below.
OBJECTIVE = "clip"        # clip, kl-forward, kl-reverse, none
POLICY = "gaussian"       # gaussian, beta, discretized
NOISE = 0.1               # reward noise std
LOW, HIGH = -1.5, 1.5     # action bounds (Beta and discretized live inside them; Gaussian actions are clipped)
SEEDS = 5 if QUICK else 20
ITERATIONS = 30 if QUICK else 100"""),
        new_code_cell("""import numpy as np
import envs, ppo_jax
from ppo_jax.run.runtime import configure_runtime

configure_runtime()   # what the CLI sets before computing: the compilation cache, CPU computations inline
env = envs.make("single-peak", noise=NOISE, low=LOW, high=HIGH)
config = envs.get_spec("single-peak").default_config().replace(objective=OBJECTIVE, policy=POLICY,
                                                                 iterations=ITERATIONS)
result = ppo_jax.run_seeds(config, env, range(SEEDS))
reward = result.metrics["reward"]
assert np.isfinite(reward).all()
print(f"{OBJECTIVE} / {POLICY}: final mean reward {reward[:, -1].mean():.3f} over {SEEDS} seeds "
      f"(compile {result.compile_seconds:.1f} s, run {result.run_seconds:.1f} s)")"""),
        new_code_cell("""from experiments.bandit_plots import band, heatmap, heatmap_label, mass_over_iterations, pyplot

plt = pyplot()
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), dpi=DPI)
mass = mass_over_iterations(result.metrics, 0, POLICY, config, LOW, HIGH)
image = heatmap(axes[0], mass, LOW, HIGH, f"{POLICY} / {OBJECTIVE}, seed 0", peaks=(env.peak_low, env.peak_high))
fig.colorbar(image, ax=axes[0], label=heatmap_label(LOW, HIGH))
band(axes[1], np.arange(1, reward.shape[1] + 1), reward, f"{OBJECTIVE} / {POLICY}")
axes[1].set(xlabel="PPO iteration", ylabel="mean reward of the batch", ylim=(-0.05, 1.1),
            title="mean and 95% CI over seeds")
axes[1].legend(frameon=False)
fig.tight_layout()
display(fig)
plt.close(fig)   # shown above; closed so that re-running the cell does not pile up figures"""),
    ),
    full_budget="20 seeds x 100 iterations",
    quick_budget="5 seeds x 30 iterations",
)

MJX_TRAINING = Notebook(
    "mjx_training",
    "Beta vs Gaussian on an MJX task",
    "Trains a Beta and a Gaussian policy (clip, the paper's preset: 1M steps, 10 seeds vmapped) on one MuJoCo task "
    "through `ppo-jax experiment beta-vs-gaussian`, then plots both return curves with 95% bands.",
    (
        new_code_cell("""TASK = "inverted-pendulum" if QUICK else "hopper"
ARGS = ["beta-vs-gaussian", "--tasks", TASK, "--out", str(OUT / "mjx_training"), "--no-figures"]
ARGS += ["--quick"] if QUICK else ["--seeds", "10"]"""),
        new_code_cell("""import subprocess, sys

# The command one would type in a shell (`ppo-jax experiment ...`), in a process of its own: this
# kernel then holds no accelerator memory while it trains.
run = subprocess.run([sys.executable, "-m", "ppo_jax.cli.main", "experiment", *ARGS], capture_output=True, text=True)
print(run.stdout[-3000:])
assert run.returncode == 0, run.stderr[-3000:]"""),
        new_code_cell("""import numpy as np
from ppo_jax.study.results_folder import load_sweep
from experiments.bandit_plots import POLICY_COLORS, band, pyplot
from ppo_jax.io.plotting import drawn

result = load_sweep(OUT / "mjx_training")
assert {c.labels["policy"] for c in result.sweep.configurations} == {"beta", "gaussian"}
plt = pyplot()
fig, ax = plt.subplots(figsize=(6, 3.8), dpi=DPI)
for c in result.sweep.configurations:
    returns = drawn("episode_return", result.metrics[c.name])  # from where every seed has ended an episode
    steps = np.arange(1, returns.shape[1] + 1) * c.config.batch_size
    band(ax, steps, returns, c.labels["policy"], POLICY_COLORS[c.labels["policy"]])
ax.set(xlabel="environment steps per seed", ylabel="mean episode return", title=f"{TASK}: Beta vs Gaussian (clip)")
ax.legend(frameon=False)
fig.tight_layout()
display(fig)
plt.close(fig)"""),
    ),
    full_budget="hopper, 1M steps, 10 seeds per policy",
    quick_budget="the experiment's `--quick` plumbing check, a tiny inverted pendulum: 8-step episodes, "
    "3 iterations of 32 samples, 2 seeds per policy; a CPU compiles it in a minute or two per policy",
    gpu_job=True,
)

THROUGHPUT = Notebook(
    "throughput",
    "Throughput: environment steps per second against seeds and environments",
    "Every seed of a configuration runs in one vmapped program, and each seed steps its own batch of environments. "
    "This measures the steps per second of all seeds together (compilation excluded) as both grow, on whatever "
    "device JAX finds. On a GPU, set ENV to an MJX task and raise SEEDS and ENVS.",
    (
        new_code_cell("""ENV = "discrete-bandit"
SEEDS = [1, 8] if QUICK else [1, 4, 16, 64]
ENVS = [32] if QUICK else [32, 256]   # environments per seed (one step each per iteration for a bandit)
ITERATIONS = 5 if QUICK else 10"""),
        new_code_cell("""import envs, ppo_jax
from ppo_jax.run.runtime import configure_runtime

configure_runtime()   # what the CLI sets before computing: the compilation cache, CPU computations inline
env = envs.make(ENV)
base = envs.get_spec(ENV).default_config().replace(iterations=ITERATIONS, minibatches=1)
rows = []
for n_envs in ENVS:
    for seeds in SEEDS:
        r = ppo_jax.run_seeds(base.replace(batch_size=n_envs), env, range(seeds))
        rows.append((n_envs, seeds, r.steps_per_second, r.compile_seconds))
        print(f"{n_envs:>5} envs x {seeds:>4} seeds: {r.steps_per_second:>12,.0f} steps/s "
              f"(compile {r.compile_seconds:.1f} s)")
device = r.timing()["device"]
assert all(sps > 0 for *_, sps, _ in rows)"""),
        new_code_cell("""from experiments.bandit_plots import pyplot

plt = pyplot()
fig, ax = plt.subplots(figsize=(6, 3.8), dpi=DPI)
for n_envs in ENVS:
    points = [(s, sps) for e, s, sps, _ in rows if e == n_envs]
    ax.plot(*zip(*points), marker="o", label=f"{n_envs} envs per seed")
ax.set(xscale="log", yscale="log", xlabel="seeds (vmapped in one program)", ylabel="environment steps per second",
       title=f"{ENV} on {device}")
ax.set_xticks(SEEDS, [str(s) for s in SEEDS])
ax.set_xticks([], minor=True)
ax.legend(frameon=False)
fig.tight_layout()
display(fig)
plt.close(fig)"""),
    ),
    full_budget="1, 4, 16 and 64 seeds x 32 and 256 environments per seed, 10 iterations each",
    quick_budget="seeds 1 and 8 x 32 environments, 5 iterations",
)

NOTEBOOKS = {nb.name: nb for nb in (FAILURE_MODES, MJX_TRAINING, THROUGHPUT)}


def header(nb: Notebook, saved: str | None = None) -> str:
    """The first cell: title, what the notebook does, and `saved` (which run produced the saved outputs)."""
    saved = saved or (
        "None: written by `python notebooks/build.py` without `--execute`, which runs it and saves its outputs."
    )
    return (
        f"# {nb.title}\n\n{nb.about}\n\n"
        f"Budgets: full ({nb.full_budget}{', a GPU job' if nb.gpu_job else ''}); "
        f"quick, with `PPO_JAX_QUICK=1` in the environment ({nb.quick_budget}).\n\n"
        f"**Saved outputs.** {saved}"
    )


def notebook(nb: Notebook) -> nbformat.NotebookNode:
    """The notebook without outputs; cell ids are stable, so that a rebuild changes only the cells that changed."""
    cells = [new_markdown_cell(header(nb)), new_code_cell(SETUP), *copy.deepcopy(nb.cells)]
    for i, cell in enumerate(cells):
        cell.id = f"{nb.name}-{i}"
    return new_notebook(
        cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}}
    )


def execute(notebook: nbformat.NotebookNode, *, quick: bool, out: Path | None = None, cwd: Path | None = None) -> float:
    """Runs `notebook` top to bottom in a fresh kernel, in place (its outputs land in the object); a
    failing cell raises nbclient's CellExecutionError. The kernel gets PPO_JAX_QUICK=1 when `quick`,
    PPO_JAX_NOTEBOOK_OUT=`out` when given, and `cwd` as its working folder (default: this folder, as
    Jupyter would). Returns the wall time in seconds."""
    env = {k: v for k, v in os.environ.items() if k not in ("PPO_JAX_QUICK", "PPO_JAX_NOTEBOOK_OUT")}
    if quick:
        env["PPO_JAX_QUICK"] = "1"
    if out is not None:
        env["PPO_JAX_NOTEBOOK_OUT"] = str(out)
    start = time.perf_counter()
    # record_timing=False: no per-cell timestamps in the saved file, so that a re-run changes only outputs.
    NotebookClient(
        notebook,
        timeout=900,
        kernel_name="python3",
        record_timing=False,
        resources={"metadata": {"path": str(cwd or HERE)}},
    ).execute(env=env)
    return time.perf_counter() - start


def machine() -> tuple[str, bool]:
    """(the machine in words, whether JAX finds a GPU), asked of a child process so that this one
    holds no accelerator memory while the notebooks run."""
    probe = (
        "import jax, json; d = jax.devices()[0]; print(json.dumps("
        "[jax.__version__, d.platform, getattr(d, 'device_kind', d.platform), jax.device_count()]))"
    )
    env = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    version, platform, kind, count = json.loads(
        subprocess.run([sys.executable, "-c", probe], env=env, check=True, capture_output=True, text=True).stdout
    )
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    where = f"a {cores}-core CPU" if platform == "cpu" else f"{count} x {kind} ({platform}) with a {cores}-core CPU"
    return f"{where}, jax {version}", platform == "gpu"


def saved_note(nb: Notebook, *, quick: bool, forced_quick: bool, where: str, seconds: float) -> str:
    budget = (
        "the quick budget, since the full one is a GPU job"
        if forced_quick
        else f"the {'quick' if quick else 'full'} budget"
    )
    command = f"python notebooks/build.py --execute{' --quick' if quick and not forced_quick else ''}"
    return (
        f"From `{command}` on {datetime.date.today():%Y-%m-%d}, on {where}: {budget}. It took {seconds:.0f} s "
        f"(load average {os.getloadavg()[0]:.1f} at the end). To re-run it: run all cells in Jupyter (with "
        f"`PPO_JAX_QUICK=1` in the environment for the quick budget), or `python notebooks/build.py --execute "
        f"{nb.name}` from the repository root, which saves the new outputs here."
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "names", nargs="*", metavar="NAME", help=f"notebooks to write (default: all): {', '.join(NOTEBOOKS)}"
    )
    parser.add_argument("--execute", action="store_true", help="run each notebook and save it with its outputs")
    parser.add_argument("--quick", action="store_true", help="with --execute: the quick budget (PPO_JAX_QUICK=1)")
    args = parser.parse_args(argv)
    for name in args.names:
        if name not in NOTEBOOKS:
            parser.error(f"notebook {name!r} is not one of these; allowed: {', '.join(NOTEBOOKS)}")
    if args.quick and not args.execute:
        parser.error("--quick needs --execute")
    where, gpu = machine() if args.execute else ("", False)
    for name in args.names or NOTEBOOKS:
        nb = NOTEBOOKS[name]
        built = notebook(nb)
        if args.execute:
            forced_quick = nb.gpu_job and not gpu and not args.quick
            quick = args.quick or forced_quick
            # A fresh working folder: the results (under runs/) are not left behind, and the saved
            # outputs name them by that relative path.
            with tempfile.TemporaryDirectory(prefix=f"ppo-jax-{name}-") as cwd:
                seconds = execute(built, quick=quick, cwd=Path(cwd))
            built.cells[0].source = header(
                nb, saved_note(nb, quick=quick, forced_quick=forced_quick, where=where, seconds=seconds)
            )
            print(f"{name}: ran in {seconds:.0f} s ({'quick' if quick else 'full'} budget)")
        nbformat.write(built, HERE / f"{name}.ipynb")
    return 0


if __name__ == "__main__":
    sys.exit(main())
