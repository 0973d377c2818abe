"""`ppo-jax experiment`: the padded discrete bandit, the sweep runner, the bandit experiments' numbers and files.

The sweeps here are the experiments' `--quick` forms (failure-discrete: n = 10 and 100, 20 seeds;
single-peak: Gaussian with clip and kl-reverse, 20 seeds), run once per module and checked
against the paper's failure modes. The one MJX run of the suite is the mjx_training notebook's
(tests/test_notebooks.py).
"""

from __future__ import annotations

import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.bandits import ARM_ABSENT, ARM_HALF, ARM_OPTIMAL, ARM_ZERO
from experiments import registry
from ppo_jax.cli import experiment as cli_experiment
from ppo_jax.study.experiment import Options
from ppo_jax.study.results_folder import load_sweep
from ppo_jax.study.sweep import group_programs

# The tests that train a sweep or run CLI subprocesses end to end are marked slow one by one; the
# rest (plans, reports, verdicts, bad input, stops) take seconds and are in the fast subset.


def run_cli(*args: str) -> int:
    return cli_experiment.main(list(args))


def two_programs(options: Options):
    """failure-double-peak's plan (Gaussian and Beta, which pack) as two programs: its Beta run with
    an option only the discretized family reads, so that each run computes what it computes alone."""
    sweep = registry.get("failure-double-peak").plan(options)
    gaussian, beta = sweep.configurations
    apart = dataclasses.replace(beta, config=beta.config.replace(discrete_bins=beta.config.discrete_bins + 1))
    assert [p.configurations for p in group_programs(dataclasses.replace(sweep, configurations=(gaussian, beta)))] == [
        (gaussian, beta)
    ]
    return dataclasses.replace(sweep, configurations=(gaussian, apart))


# ---- the padded bandit ---------------------------------------------------------------------------


@pytest.mark.parametrize("k", [2, 10, 37])
def test_a_padded_task_is_the_k_arm_bandits_and_the_rest_are_absent(k):
    env, small = envs.make("discrete-bandit", num_actions=100), envs.make("discrete-bandit", num_actions=k)
    own = jax.jit(small.sample_task)(jax.random.key(k))
    task = jax.device_get(jax.jit(env.padded_task)(own))
    group, means = task["group"], task["means"]
    np.testing.assert_array_equal(means[:k], np.asarray(own["means"]))
    assert np.sum(group == ARM_OPTIMAL) == 1 and np.all(group[k:] == ARM_ABSENT) and np.all(means[k:] == 0.0)
    assert np.sum(group == ARM_HALF) == k // 2 - 1 and np.sum(group == ARM_ZERO) == k - k // 2
    logits = env.mask_absent_logits(jnp.zeros(100), task)
    probs = np.asarray(jax.nn.softmax(logits))
    assert np.all(probs[k:] == 0.0)
    np.testing.assert_allclose(probs[:k], 1.0 / k, rtol=1e-6)


def test_a_padded_run_starts_on_the_task_it_draws_alone():
    """Each run of a program of several arm counts starts on the task (and with the state key) that
    the same seed's run of its arm count draws alone, and its absent arms' logits are masked."""
    from ppo_jax.core.train import make_trainer
    from ppo_jax.run.runtime import compiler_options
    from ppo_jax.run.starts import seed_keys
    from ppo_jax.study.program_runner import setup_for
    from ppo_jax.study.sweep import Configuration, Program

    def compiled(init, keys):  # as run_seeds compiles its init
        return jax.device_get(jax.jit(init).lower(keys).compile(compiler_options())(keys))

    config = envs.get_spec("discrete-bandit").default_config()
    counts, seeds = (10, 100), (0, 1, 2)
    program = Program(
        tuple(Configuration(f"n{n}", {}, "discrete-bandit", {"num_actions": n}, config, seeds) for n in counts),
        {"num_actions": 100},
        "num_actions",
    )
    env = envs.make("discrete-bandit", num_actions=100)
    keys = seed_keys(seeds * len(counts))
    padded = compiled(lambda keys: setup_for(program, env)(jax.vmap(make_trainer(config, env).init)(keys), keys), keys)
    for i, n in enumerate(counts):
        alone = compiled(jax.vmap(make_trainer(config, envs.make("discrete-bandit", num_actions=n)).init), keys[:3])
        rows = slice(3 * i, 3 * i + 3)
        for name in ("means", "group"):
            np.testing.assert_array_equal(padded.env_state.task[name][rows, :, :n], alone.env_state.task[name])
        assert np.all(padded.env_state.task["group"][rows, :, n:] == ARM_ABSENT)
        np.testing.assert_array_equal(jax.random.key_data(padded.key[rows]), jax.random.key_data(alone.key))
        logits = padded.params["policy"]["params"]["logits"][rows]
        assert np.all(logits[:, n:] < -1e8) and np.all(logits[:, :n] == 0.0)


def test_arm_counts_and_objectives_share_one_program():
    sweep = registry.get("failure-discrete").plan(Options())
    (program,) = group_programs(sweep)  # arm counts vmapped, the three objectives packed
    assert len(sweep.configurations) == 30
    assert program.vmapped == "num_actions" and program.env_params["num_actions"] == 100
    assert len(program.seeds) == 600
    assert {c.config.objective for c in program.configurations} == {"clip", "kl-forward", "kl-reverse"}


# ---- failure-discrete ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def discrete(tmp_path_factory):
    out = tmp_path_factory.mktemp("failure-discrete")
    assert run_cli("failure-discrete", "--quick", "--out", str(out)) == 0
    return out


@pytest.mark.slow
def test_failure_discrete_shows_failure_mode_3(discrete):
    summary = {c["name"]: c for c in json.loads((discrete / "summary.json").read_text())["configurations"]}
    rate = {name: c["converged_rate"] for name, c in summary.items()}
    # At n = 100 clipping fails often (paper: 0.50) and reverse KL rarely (paper: 1.0); with 20
    # seeds each rate has a Wilson CI of about +-0.2, hence the margins.
    assert rate["kl-reverse_n100"] >= 0.85
    assert rate["clip_n100"] <= 0.8
    assert rate["kl-reverse_n100"] > rate["clip_n100"] and rate["kl-forward_n100"] >= rate["clip_n100"]
    assert summary["clip_n100"]["stuck_rate"] >= 0.15  # the failing runs sit on the 0.5-arms
    # With 10 arms (the same program, 90 arms masked) every objective finds the optimal arm.
    assert min(rate[f"{o}_n10"] for o in ("clip", "kl-forward", "kl-reverse")) >= 0.9
    for c in summary.values():
        low, high = c["converged_rate_ci95"]
        assert low <= c["converged_rate"] <= high and c["seeds"] == 20


@pytest.mark.slow
def test_failure_discrete_files(discrete):
    rows = list(csv.DictReader((discrete / "results.csv").open()))
    assert len(rows) == 6 * 20
    assert {
        "configuration",
        "objective",
        "num_actions",
        "seed",
        "final_return",
        "p_optimal",
        "converged",
        "stuck",
    } <= set(rows[0])
    metrics = np.load(discrete / "metrics" / "clip_n10.npz")
    assert metrics["p_optimal"].shape == (20, 50)
    report = (discrete / "report.md").read_text()
    assert "| P(converge), n = 100, clip | 0.50 (ref) |" in report and "failure_discrete.png" in report
    assert (discrete / "failure_discrete.png").stat().st_size > 10_000 and (discrete / "failure_discrete.svg").exists()


@pytest.mark.slow
def test_replot_redraws_from_the_folder_alone(discrete, capsys):
    (discrete / "failure_discrete.png").unlink()
    (discrete / "report.md").unlink()
    assert run_cli("--replot", str(discrete)) == 0
    assert (discrete / "failure_discrete.png").exists() and (discrete / "report.md").exists()
    assert "P(converge), n = 100, kl-reverse" in capsys.readouterr().out
    assert load_sweep(discrete).sweep.experiment == "failure-discrete"


# ---- one configuration and seed, one run, by every entry point ----------------------------------

OBJECTIVES = ("clip", "kl-forward", "kl-reverse")
ROLLOUT = ("reward", "episode_return", "episodes")  # what the first rollout alone decides


@pytest.fixture(scope="module")
def entry_points(tmp_path_factory):
    """failure-discrete with all ten arm counts in one program (600 runs: 20 seeds, 3 iterations),
    and the quick start (`ppo-jax train discrete-bandit --objective all`, 60 runs) on the same seeds."""
    from ppo_jax.cli import main as cli
    from ppo_jax.study.runner import run_sweep

    options = Options(seeds=20, config_sets={"iterations": "3"})
    sweep = run_sweep(registry.get("failure-discrete").plan(options), log=lambda line: None)
    out = tmp_path_factory.mktemp("quickstart") / "run"
    argv = ["train", "discrete-bandit", "--objective", "all", "--seeds", "20", "--iterations", "3"]
    assert cli.main([*argv, "--out", str(out), "--no-progress"]) == 0
    from ppo_jax.io.results import without_bin_edges

    quick = {}
    for objective in OBJECTIVES:
        with np.load(out / f"{objective}_softmax" / "metrics.npz") as f:
            metrics = without_bin_edges({k: f[k] for k in f.files if k != "seed"}, "metrics.npz")
            quick[objective] = metrics
    return sweep.metrics, quick


@pytest.mark.slow
def test_the_quick_start_is_the_experiments_n100_runs_bit_for_bit(entry_points):
    """Seed k of the quick start is seed k of failure-discrete's n = 100 configuration, every metric
    at every iteration, though the experiment's program holds 600 runs of ten arm counts and the
    quick start's 60 of one (the task each run draws and XLA's reductions make it so)."""
    experiment, quick = entry_points
    for objective in OBJECTIVES:
        mine = experiment[f"{objective}_n100"]
        assert set(quick[objective]) <= set(mine)
        for name, values in quick[objective].items():
            np.testing.assert_array_equal(values, mine[name], err_msg=f"{objective} {name}")


@pytest.mark.slow
def test_fewer_arms_in_the_experiments_program_start_as_they_do_alone(entry_points):
    """A 10-arm configuration inside the 100-arm program: its first rollout (task, actions, rewards)
    is that of the 10-arm bandit alone, bit for bit; its updates sum over 100 padded arms and round
    otherwise (docs/design.md, Determinism)."""
    from ppo_jax.run.packed import run_packed

    experiment, _ = entry_points
    base = envs.get_spec("discrete-bandit").default_config().replace(iterations=3)
    configs = [base.replace(objective=o) for o in OBJECTIVES]
    alone = run_packed(configs, envs.make("discrete-bandit", num_actions=10), [range(20)] * 3)
    for objective, result in zip(OBJECTIVES, alone, strict=True):
        padded = experiment[f"{objective}_n10"]
        for name in ROLLOUT:
            np.testing.assert_array_equal(result.metrics[name][:, 0], padded[name][:, 0], err_msg=name)
        assert np.all(padded["policy/logits"][..., 10:] < -1e8)  # the 90 absent arms stay masked


# ---- single peak and score weighting ------------------------------------------------------------


@pytest.mark.slow
def test_failure_single_peak_gaussian_clip_climbs_then_drifts_off(tmp_path):
    assert run_cli("failure-single-peak", "--quick", "--out", str(tmp_path)) == 0
    summary = {c["name"]: c for c in json.loads((tmp_path / "summary.json").read_text())["configurations"]}
    clip, reverse = summary["clip_gaussian"], summary["kl-reverse_gaussian"]
    assert clip["final_return"] < 0.05  # paper (ref): 0.01
    assert clip["peak_reward"] > 0.5 and clip["peak_iteration"] <= 30  # ... after climbing onto the peak
    assert reverse["final_return"] > 0.6  # paper (ref): 0.995; some seeds drift (see report.md)
    assert (tmp_path / "single_peak.png").exists() and (tmp_path / "single_peak_policies.png").exists()


@pytest.mark.slow
def test_score_weighting_gaussian_tail_samples_weigh_more(tmp_path):
    assert run_cli("score-weighting", "--quick", "--out", str(tmp_path)) == 0
    summary = {c["name"]: c for c in json.loads((tmp_path / "summary.json").read_text())["configurations"]}
    assert summary["gaussian"]["top5_contribution_share"] > summary["beta"]["top5_contribution_share"] + 0.02
    metrics = np.load(tmp_path / "metrics" / "gaussian.npz")
    np.testing.assert_allclose(metrics["contribution"].sum(axis=1), 1.0, rtol=1e-3)  # shares of the update


@pytest.mark.parametrize("tanh_squash,gaussian_scale", [(False, "exp"), (True, "softplus"), (True, "exp")])
def test_gaussian_mass_per_cell_matches_the_familys_own_samples(tanh_squash, gaussian_scale):
    from experiments.bandit_plots import mass_over_iterations
    from ppo_jax.core import distributions as D
    from ppo_jax.core.config import PPOConfig

    low, high, cells = -1.5, 1.5, 12
    config = PPOConfig(policy="gaussian", tanh_squash=tanh_squash, gaussian_scale=gaussian_scale)
    family = D.make_family(config, envs.make("single-peak").action_space)
    scale = family.scale_param
    metrics = {"policy/loc": np.array([[[0.4], [-0.9]]]), f"policy/{scale}": np.array([[[-0.5], [0.7]]])}
    mass = mass_over_iterations(metrics, 0, "gaussian", config, low, high, cells)
    assert mass.shape == (3, cells)
    np.testing.assert_allclose(mass.sum(axis=1), 1.0, atol=1e-9)
    n = 200_000
    for i, (loc, raw) in enumerate([(0.0, 0.0), (0.4, -0.5), (-0.9, 0.7)]):  # iteration 0: the initial policy
        params = {"loc": jnp.full((n, 1), loc), scale: jnp.full((n, 1), raw)}
        a = np.asarray(family.env_action(family.sample(params, jax.random.PRNGKey(i))))[:, 0]
        cell = np.clip(((a - low) / (high - low) * cells).astype(int), 0, cells - 1)
        np.testing.assert_allclose(mass[i], np.bincount(cell, minlength=cells) / n, atol=5e-3)


# ---- plans and bad input (nothing compiled) -----------------------------------------------------


def test_every_experiment_plans_its_paper_set_up():
    for name in registry.EXPERIMENTS:
        module = registry.get(name)
        sweep = module.plan(Options())
        assert sweep.experiment == name and sweep.configurations
        assert all(hasattr(module, f) for f in ("claims", "figures", "DESCRIPTION", "KIND"))
    bvg = registry.get("beta-vs-gaussian").plan(Options(tasks=("humanoid", "hopper")))
    assert [c.name for c in bvg.configurations] == [
        "humanoid_beta",
        "humanoid_gaussian",
        "hopper_beta",
        "hopper_gaussian",
    ]
    assert all(
        len(c.seeds) == 10 and c.config.iterations * c.config.batch_size >= 1_000_000 for c in bvg.configurations
    )


def test_mjx_experiments_evaluate_once_and_cap_the_solver_where_the_check_chose_to():
    from experiments.mjx_sweep import EVALUATION, SOLVER_CAPS

    appendix = registry.get("mujoco-appendix")
    full = appendix.plan(Options(tasks=("hopper", "halfcheetah")))
    for c in full.configurations:
        assert (c.config.num_evals, c.config.eval_envs) == (EVALUATION["num_evals"], EVALUATION["eval_envs"])
        caps = SOLVER_CAPS.get(c.labels["task"], {"solver_iterations": None, "ls_iterations": None})
        assert {k: c.env_params[k] for k in caps} == caps, c.name
    assert full.configurations[0].env_params["ls_iterations"] == 8  # hopper's caps
    assert full.configurations[-1].env_params["ls_iterations"] is None  # halfcheetah keeps brax's
    # --set env.KEY overrides the table; --quick keeps brax's settings and evaluates nothing.
    mine = appendix.plan(Options(tasks=("hopper",), env_sets={"ls_iterations": "16"}))
    assert {c.env_params["ls_iterations"] for c in mine.configurations} == {16}
    quick = appendix.plan(Options(quick=True))
    assert all(c.env_params["ls_iterations"] is None and c.config.eval_envs == 0 for c in quick.configurations)


def test_the_appendix_is_one_program_per_task():
    # Each task's nine configurations (Gaussian and Beta, the objectives, the scaling variants)
    # pack into one program of 90 runs: 8 programs for the paper's tasks, one for --quick.
    from experiments.mjx_sweep import PAPER_TASKS

    programs = group_programs(registry.get("mujoco-appendix").plan(Options()))
    assert [p.configurations[0].labels["task"] for p in programs] == list(PAPER_TASKS)
    for p in programs:
        assert len({c.labels["task"] for c in p.configurations}) == 1 and len(p.configurations) == 9
        assert sorted({c.config.policy for c in p.configurations}) == ["beta", "gaussian"] and len(p.seeds) == 90
    assert len(group_programs(registry.get("mujoco-appendix").plan(Options(quick=True)))) == 1


def test_the_appendix_projection_counts_programs_in_flight_as_running_at_once():
    # Two programs of 9 iterations, measured two in flight: the run phase is their projected seconds
    # summed and halved (they shared the device the whole time), the compile the longer one's when
    # each compiled in a process of its own, else both one after another.
    from experiments.mujoco_appendix import projected_cost
    from ppo_jax.study.sweep import CHECKPOINTS_PER_RUN, SweepResult

    plan = registry.get("mujoco-appendix").plan(Options(tasks=("hopper",)))
    programs = {c.name: ("g" if c.config.policy == "gaussian" else "b") for c in plan.configurations}
    cost = {"g": (1.0, 0.5, 100, 4.0, 2), "b": (2.0, 1.0, 200, 6.0, 3)}  # s/it, eval s, eval steps, ckpt s, writes

    def timing(p, in_flight, precompiled):
        per_it, eval_s, steps, ckpt_s, writes = cost[p]
        total = {"compile_seconds": 10.0 if p == "g" else 30.0, "eval_seconds": eval_s, "eval_steps": steps}
        total |= {"checkpoint_seconds": ckpt_s, "checkpoints": writes}
        out = {"program": p, "seconds_per_iteration": per_it, "total": total, "in_flight": in_flight}
        return out | ({"precompile": {"seconds": 100.0, "ok": True}} if precompiled else {})

    config = plan.configurations[0].config
    assert config.iterations == 489 and config.eval_envs > 0
    short = dataclasses.replace(
        plan,
        configurations=tuple(
            dataclasses.replace(c, config=dataclasses.replace(c.config, iterations=9)) for c in plan.configurations
        ),
    )

    def each(p):  # 489 iterations, num_evals evaluations of 1000 steps, CHECKPOINTS_PER_RUN writes
        per_it, eval_s, steps, ckpt_s, writes = cost[p]
        return 489 * per_it + config.num_evals * 1000 * eval_s / steps + CHECKPOINTS_PER_RUN * ckpt_s / writes

    two = projected_cost(SweepResult(short, {}, {n: timing(p, 2, True) for n, p in programs.items()}))
    assert two["in_flight"] == 2 and two["parallel"]
    assert two["run_seconds"] == pytest.approx((each("g") + each("b")) / 2)
    assert two["compile_seconds"] == pytest.approx(130.0)  # the longer compile process and its run's compile
    one = projected_cost(SweepResult(short, {}, {n: timing(p, 1, False) for n, p in programs.items()}))
    assert one["run_seconds"] == pytest.approx(each("g") + each("b")) and one["compile_seconds"] == pytest.approx(40.0)
    assert projected_cost(SweepResult(plan, {}, {n: timing(p, 2, True) for n, p in programs.items()})) is None


def test_the_appendix_cost_table_names_each_programs_card():
    # Calls of one appendix land on different cards: each program's row shows the one it ran on
    # (its timing's `device`), a program of an older folder without one the folder's.
    from experiments.mujoco_appendix import cost_lines
    from ppo_jax.study.sweep import SweepResult

    plan = registry.get("mujoco-appendix").plan(Options(tasks=("hopper",)))
    cards = {"gaussian": "gpu:NVIDIA H100 80GB HBM3 x1", "beta": None}
    timing = {
        c.name: {"program": c.config.policy, **({"device": cards[c.config.policy]} if cards[c.config.policy] else {})}
        for c in plan.configurations
    }
    lines = cost_lines(SweepResult(plan, {}, timing, device="gpu:NVIDIA H200 x1"))
    assert lines[2].startswith("Devices: gpu:NVIDIA H100 80GB HBM3 x1, gpu:NVIDIA H200 x1.")
    rows = {
        line.split(" | ")[0][2:]: line.split(" | ")[1]
        for line in lines
        if line.startswith("| gaussian") or line.startswith("| beta")
    }
    assert rows == {"gaussian": "NVIDIA H100 80GB HBM3 x1", "beta": "NVIDIA H200 x1"}


@pytest.mark.parametrize(
    "args, words",
    [
        (["no-such"], "unknown experiment"),
        ([], "name is missing"),
        (["failure-discrete", "--set", "objective=clip"], "changes what this experiment sweeps"),
        (["failure-discrete", "--set", "env.num_actions=many"], "env.num_actions"),
        (["failure-single-peak", "--set", "lr=-1"], "lr=-1.0 is invalid"),
        (["failure-single-peak", "--seeds", "0"], "--seeds 0"),
        # The same bound as `ppo-jax train --seeds` (ppo_jax.core.config.MAX_SEEDS), named in the message.
        (
            ["failure-single-peak", "--seeds", "1048577"],
            "--seeds 1048577 is invalid; allowed: an integer in [1, 1048576]",
        ),
        (["beta-vs-gaussian", "--tasks", "pong"], "not an MJX task"),
        # A comma list with a hole or a repeat is refused, not read as the tasks it names.
        (["mujoco-appendix", "--tasks", "hopper,,walker2d"], "--tasks 'hopper,,walker2d' has an empty entry"),
        (["mujoco-appendix", "--tasks", "hopper,"], "--tasks 'hopper,' has an empty entry"),
        (["mujoco-appendix", "--tasks", "hopper,hopper"], "--tasks 'hopper,hopper' repeats 'hopper'"),
        (["score-weighting", "--set", "tanh_squash=true"], "changes what this experiment sweeps"),
        (["--replot", "/nonexistent/folder"], "no readable experiment results"),
        (["failure-single-peak", "--in-flight", "5"], "--in-flight 5 is invalid; allowed: an integer in [1, 4]"),
        (["failure-single-peak", "--compile-processes", "-1"], "--compile-processes -1 is invalid"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, words, capsys):
    assert run_cli(*args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "allowed" in err


def test_list_names_every_experiment(capsys):
    from ppo_jax.cli.main import main

    assert main(["experiment", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in registry.EXPERIMENTS)


# ---- stopping (SIGINT/SIGTERM) --------------------------------------------------------------------


def test_a_stopped_sweep_keeps_what_ran_and_skips_the_rest():
    from ppo_jax.study import runner

    sweep = two_programs(Options(quick=True))
    programs = group_programs(sweep)
    asked = []

    def should_stop():  # asked once per program before it starts, then before each chunk
        asked.append(1)
        return len(asked) > 2  # the first program runs one chunk; the others never start

    # One program at a time (the default on a single-core CPU), so that the stops count in this order.
    result = runner.run_sweep(sweep, log=lambda line: None, should_stop=should_stop, workers=1)
    assert len(programs) > 1
    assert [c.name for c in result.sweep.configurations] == [c.name for c in programs[0].configurations]
    for c in result.sweep.configurations:
        done = result.timing[c.name]["iterations_done"]
        assert 0 < done < c.config.iterations
        assert np.asarray(result.metrics[c.name]["episode_return"]).shape == (len(c.seeds), done)


def test_a_program_stopped_while_compiling_is_left_out_without_an_error():
    # The stop comes after the first program has started (asked before it) and before its first
    # chunk (asked before each dispatch): that program has no iteration to summarise or keep.
    from ppo_jax.study import runner

    sweep = registry.get("failure-double-peak").plan(Options(quick=True))
    asked, lines = [], []

    def should_stop():
        asked.append(1)
        return len(asked) > 1

    result = runner.run_sweep(sweep, log=lines.append, should_stop=should_stop, workers=1)
    assert result.sweep.configurations == () and result.metrics == {}
    assert any("stopped before its first iteration" in line for line in lines), lines


def test_an_experiment_stopped_before_anything_ran_writes_nothing(tmp_path, monkeypatch, capsys):
    import contextlib
    import signal

    from ppo_jax.cli import common

    monkeypatch.setattr(common, "stop_on_signals", lambda: contextlib.nullcontext([signal.SIGTERM]))
    out = tmp_path / "run"
    assert run_cli("failure-discrete", "--quick", "--out", str(out)) == 128 + signal.SIGTERM
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "stopped by SIGTERM before any configuration ran; nothing written" in err
    assert not out.exists()  # the folder it had made is removed again


def test_runs_cut_short_are_compared_at_the_iterations_both_did():
    from experiments import beta_vs_gaussian
    from ppo_jax.study.sweep import SweepResult

    sweep = beta_vs_gaussian.plan(Options(quick=True))
    (beta,), (gaussian,) = ([c for c in sweep.configurations if c.labels["policy"] == p] for p in ("beta", "gaussian"))
    assert beta.config.iterations == gaussian.config.iterations == 3
    seeds = len(beta.seeds)
    metrics = {
        beta.name: {"episode_return": np.full((seeds, 2), 5.0)},  # stopped after 2 of 3
        gaussian.name: {"episode_return": np.tile([1.0, 1.0, 100.0], (seeds, 1))},
    }
    claims = beta_vs_gaussian.claims(SweepResult(sweep, metrics, {}))
    assert claims[0].what.endswith("(at iteration 2 of 3: cut short)")
    assert claims[0].measured.startswith("5") and " vs 1" in claims[0].measured  # not Gaussian's 34 over 3
    assert claims[1].measured == "1 of 1"


@pytest.mark.slow
def test_paper_preset_plot_draws_every_curve_and_rejects_a_bad_with(tmp_path):
    from experiments import mjx_paper_preset

    nan = np.full((3, 4), np.nan, np.float32)
    evaluated = nan.copy()
    evaluated[:, [1, 3]] = 5.0
    np.savez(tmp_path / "curves_beta.npz", episode_return=np.ones((3, 4), np.float32), eval_return=evaluated)
    other = tmp_path / "gaussian.npz"
    np.savez(other, episode_return=np.zeros((3, 2), np.float32), eval_return=nan[:, :2])  # never evaluated
    assert mjx_paper_preset.main(["--plot", str(tmp_path), "--with", f"Gaussian run={other}"]) == 0
    assert (tmp_path / "returns.png").stat().st_size > 0 and (tmp_path / "returns.svg").exists()
    with pytest.raises(SystemExit) as bad:
        mjx_paper_preset.main(["--plot", str(tmp_path), "--with", "no-equals-sign"])
    assert bad.value.code == 2
    with pytest.raises(SystemExit) as empty:
        mjx_paper_preset.main(["--plot", str(tmp_path / "none")])
    assert empty.value.code == 2


# ---- programs in flight, and compiled in processes of their own ------------------------------------


@pytest.mark.slow
def test_programs_compiled_in_processes_of_their_own_are_loaded_and_give_the_same_results():
    # Two programs (one per family, kept apart: two_programs), one in flight at a time, each
    # compiled first in a process of its own (ppo_jax.study.precompile) into this worker's
    # compilation cache: the run finds what
    # those processes compiled there, and its results are bit for bit those of the same sweep
    # compiled in its own thread. On a CPU the run does not load the programs the processes wrote
    # (ppo_jax.run.lowering says why). 5 seeds:
    # programs of a shape no other test compiles, so the hits are the compile processes' entries.
    from ppo_jax.study import runner

    sweep = two_programs(Options(seeds=5, quick=True))
    assert len(group_programs(sweep)) == 2
    events = []
    listener = lambda name, **kwargs: events.append(name)  # noqa: E731
    jax.monitoring.register_event_listener(listener)
    try:
        lines = []
        precompiled = runner.run_sweep(sweep, log=lines.append, workers=1, compile_processes=2)
    finally:
        jax.monitoring.unregister_event_listener(listener)
    assert any("process(es) of their own" in line for line in lines), lines
    # Each program's init, at least (its chunk may compile under the cache's 0.5 s threshold, and so
    # not be written, on a busy host).
    assert events.count("/jax/compilation_cache/cache_hits") >= 2
    assert all(precompiled.timing[c.name]["precompile"]["ok"] for c in sweep.configurations)
    # Runs from iteration 0: their compile processes' seconds over the calls are this call's.
    records = [precompiled.timing[c.name]["precompile"] for c in sweep.configurations]
    assert all(r["total_seconds"] == r["seconds"] > 0 for r in records), records
    alone = runner.run_sweep(sweep, log=lambda line: None, workers=2, compile_processes=0)
    assert not any("loaded" in run.timing[c.name] for run in (precompiled, alone) for c in sweep.configurations)
    assert set(alone.metrics) == set(precompiled.metrics) == {c.name for c in sweep.configurations}
    for name, metrics in alone.metrics.items():
        for key, value in metrics.items():
            np.testing.assert_array_equal(precompiled.metrics[name][key], value, err_msg=f"{name}: {key}")


def test_the_solver_check_plans_both_settings_and_reads_speed_and_learning_from_a_sweep():
    # Nothing compiled: the plan's two settings per task, then its summary of a sweep result made
    # here (capped twice as fast, the same final returns within noise: "within").
    from experiments.benchmarks import solver_check
    from ppo_jax.study.sweep import SweepResult

    sweep = solver_check.plan(("hopper",), seeds=4, iterations=12, caps=(2, 8))
    brax, capped = sweep.configurations
    assert (brax.labels["setting"], capped.labels["setting"]) == ("brax", "capped")
    assert brax.env_params["ls_iterations"] is None and capped.env_params["ls_iterations"] == 8
    assert brax.config.eval_envs == 0 and brax.config.iterations == 12 and brax.seeds == (0, 1, 2, 3)
    rng = np.random.default_rng(0)
    returns = {c.name: 100 + rng.normal(0, 1, (4, 12)) for c in sweep.configurations}
    timing = {brax.name: {"seconds_per_iteration": 0.6}, capped.name: {"seconds_per_iteration": 0.3}}
    result = SweepResult(sweep, {n: {"episode_return": r} for n, r in returns.items()}, timing)
    row = solver_check.summarize(result)["tasks"]["hopper"]
    assert row["speedup"] == pytest.approx(2.0)
    assert row["difference"]["within"]
    returns[capped.name] += 50  # capped learns otherwise: the CI of the difference leaves 0
    shifted = SweepResult(sweep, {n: {"episode_return": r} for n, r in returns.items()}, timing)
    assert not solver_check.summarize(shifted)["tasks"]["hopper"]["difference"]["within"]


def test_a_stop_counts_only_this_commands_configurations_as_cut_short_or_not_run():
    # The folder's other --tasks (here: held results of the other family, finished) are part of the
    # result but neither cut short nor "not run" by this command.
    from ppo_jax.cli.experiment import stopped_summary
    from ppo_jax.study.sweep import SweepResult

    planned = registry.get("beta-vs-gaussian").plan(Options(quick=True))
    beta, gaussian = (next(c for c in planned.configurations if c.labels["policy"] == p) for p in ("beta", "gaussian"))
    this = dataclasses.replace(planned, configurations=(beta,))
    held_only = dataclasses.replace(planned, configurations=(gaussian,))
    done = {"iterations_done": gaussian.config.iterations}
    timing = {gaussian.name: done, beta.name: {"iterations_done": 1}}
    result = SweepResult(planned, {gaussian.name: {}, beta.name: {}}, timing)
    assert stopped_summary(this, result) == ([beta.name], 0)
    assert stopped_summary(this, SweepResult(held_only, {gaussian.name: {}}, {gaussian.name: done})) == ([], 1)


@pytest.mark.parametrize(
    "kind, backend, expected", [("mjx", "gpu", 16), ("mjx", "cpu", 0), ("bandit", "gpu", 0), ("bandit", "cpu", 0)]
)
def test_compile_processes_default_to_one_per_program_for_mjx_on_a_gpu_only(kind, backend, expected, monkeypatch):
    from ppo_jax.cli.experiment import default_compile_processes

    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    assert default_compile_processes(kind, 16) == expected


def test_drop_tasks_takes_a_task_out_of_a_results_folder_and_keeps_the_rest(tmp_path):
    from ppo_jax.core.config import ConfigError, PPOConfig
    from ppo_jax.study.results_folder import save_sweep
    from ppo_jax.study.sweep import Configuration, Sweep, SweepResult
    from ppo_jax.study.tasks import drop_tasks

    configurations = [
        Configuration(f"{task}_{v}", {"task": task, "variant": v}, task, {}, PPOConfig(iterations=3), (0, 1))
        for task in ("hopper", "reacher")
        for v in ("a", "b")
    ]
    metrics = {c.name: {"episode_return": np.full((2, 3), float(i))} for i, c in enumerate(configurations)}
    timing = {c.name: {"program": f"{c.labels['task']}-prog", "iterations_done": 3} for c in configurations}
    save_sweep(
        SweepResult(Sweep("mujoco-appendix", tuple(configurations)), metrics, timing, wall_seconds=5.0), tmp_path
    )
    (tmp_path / "programs" / "reacher-prog" / "checkpoints").mkdir(parents=True)
    (tmp_path / "programs" / "hopper-prog").mkdir(parents=True)

    assert drop_tasks(tmp_path, ["reacher"]) == ["reacher_a", "reacher_b"]
    left = load_sweep(tmp_path)
    assert [c.name for c in left.sweep.configurations] == ["hopper_a", "hopper_b"]
    assert left.metrics["hopper_b"]["episode_return"][0, 0] == 1.0 and left.wall_seconds == 5.0
    assert sorted(p.name for p in (tmp_path / "metrics").iterdir()) == ["hopper_a.npz", "hopper_b.npz"]
    assert [p.name for p in (tmp_path / "programs").iterdir()] == ["hopper-prog"]
    with pytest.raises(ConfigError, match="holds no task 'reacher'; allowed: hopper"):
        drop_tasks(tmp_path, ["reacher"])


def test_merge_tasks_adds_a_folders_tasks_as_if_they_had_run_there(tmp_path):
    from ppo_jax.core.config import ConfigError, PPOConfig
    from ppo_jax.study.results_folder import save_sweep
    from ppo_jax.study.sweep import Configuration, Sweep, SweepResult
    from ppo_jax.study.tasks import merge_tasks

    def folder(name, tasks, wall, calls, device, experiment="mujoco-appendix"):
        configurations = tuple(
            Configuration(f"{t}_{v}", {"task": t, "variant": v}, t, {}, PPOConfig(iterations=3), (0, 1))
            for t in tasks
            for v in ("a", "b")
        )
        metrics = {c.name: {"episode_return": np.full((2, 3), float(len(c.name)))} for c in configurations}
        timing = {c.name: {"program": f"{c.labels['task']}-prog", "iterations_done": 3} for c in configurations}
        result = SweepResult(
            Sweep(experiment, configurations, 10), metrics, timing, f"cmd {name}", wall, device, calls=calls
        )
        save_sweep(result, tmp_path / name)
        return tmp_path / name

    into = folder("into", ("hopper", "reacher"), 5.0, 2, "gpu:H100")
    source = folder("source", ("halfcheetah",), 7.5, 3, "gpu:H200")
    assert merge_tasks(into, source) == ["halfcheetah_a", "halfcheetah_b"]
    merged = load_sweep(into)
    names = ["hopper_a", "hopper_b", "reacher_a", "reacher_b", "halfcheetah_a", "halfcheetah_b"]
    assert [c.name for c in merged.sweep.configurations] == names
    assert merged.metrics["halfcheetah_b"]["episode_return"][0, 0] == len("halfcheetah_b")
    assert merged.metrics["hopper_a"]["episode_return"][0, 0] == len("hopper_a")
    assert merged.timing["halfcheetah_a"] == {"program": "halfcheetah-prog", "iterations_done": 3}
    assert (merged.wall_seconds, merged.calls, merged.device) == (12.5, 5, "gpu:H200")
    assert merged.command == "cmd into ; cmd source" and merged.sweep.final_window == 10
    with pytest.raises(ConfigError, match="both hold task 'halfcheetah'; allowed: tasks of one folder only"):
        merge_tasks(into, source)
    other = folder("other", ("swimmer",), 1.0, 1, "cpu", experiment="beta-vs-gaussian")
    with pytest.raises(ConfigError, match="holds results of 'beta-vs-gaussian', not 'mujoco-appendix'"):
        merge_tasks(into, other)
    assert [c.name for c in load_sweep(into).sweep.configurations] == names  # refused: nothing written
