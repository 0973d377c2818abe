"""`ppo-jax experiment range-considered`: its plan (the axes, the defaults, what is not swept, the
programs), its claims' verdicts on synthetic results, bad input, and the --quick run end to end;
the same for its MuJoCo part (--tasks)."""

from __future__ import annotations

import dataclasses
import json
import zlib

import numpy as np
import pytest

from experiments import failure_discrete, failure_double_peak, failure_single_peak
from experiments import range_considered as rc
from ppo_jax.cli import experiment as cli_experiment
from ppo_jax.study.experiment import Options, description_of, kind_of
from ppo_jax.study.report import report_text
from ppo_jax.study.results_folder import load_sweep
from ppo_jax.study.sweep import CHECKPOINTS_PER_RUN, SweepResult, group_programs

# ---- the plan (nothing compiled) ----------------------------------------------------------------


@pytest.fixture(scope="module")
def full():
    return rc.plan(Options())


def test_each_axis_spans_the_papers_range_log_spaced_with_its_defaults():
    assert rc.AXIS["clip_eps"].values == (0.05, 0.1, 0.2, 0.3, 0.5)
    assert rc.AXIS["kl_beta"].values == (0.1, 0.3, 1.0, 3.0, 10.0)
    assert rc.AXIS["lr"].values == (0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
    assert rc.AXIS["epochs"].values == (1, 3, 10, 20, 40)
    for axis in rc.AXES:
        ratios = np.diff(np.log10(axis.values))
        # About even steps in log (each x1.5 to x3.4): log-spaced, not linear (0.2 -> 0.3 is x1.5).
        assert np.all(ratios >= np.log10(1.45)) and np.all(ratios <= np.log10(3.4)), axis.name
        assert 5 <= len(axis.values) <= 7
    assert [a.packed for a in rc.AXES] == [True, True, True, False]  # epochs: a program per value


def test_the_plan_sweeps_one_axis_at_a_time_around_each_failure_modes_defaults(full):
    names = [c.name for c in full.configurations]
    assert len(names) == len(set(names)) == 252 and sum(len(c.seeds) for c in full.configurations) == 5040
    assert all(c.seeds == tuple(range(20)) for c in full.configurations)
    defaults = {"clip_eps": 0.2, "kl_beta": 3.0, "lr": 0.1}
    epochs = {"single-peak": 10, "double-peak": 20, "discrete": 10}
    lines = {(c.labels["mode"], c.labels["objective"], c.labels["policy"]) for c in full.configurations}
    assert lines == {
        (mode, o, p)
        for mode, families in (
            ("single-peak", ("gaussian", "beta", "discretized")),
            ("double-peak", ("gaussian", "beta")),
            ("discrete", ("softmax",)),
        )
        for o in ("clip", "kl-forward", "kl-reverse")
        for p in families
    }
    for mode, objective, policy in lines:
        mine = [c for c in full.configurations if c.labels["mode"] == mode and c.labels["objective"] == objective]
        mine = [c for c in mine if c.labels["policy"] == policy]
        point_defaults = {**defaults, "epochs": epochs[mode]}
        swept = {c.labels["axis"] for c in mine}
        # epsilon only under clip, beta only under the KL penalties: the other objectives' losses ignore it.
        assert swept == {"default", "lr", "epochs", "clip_eps" if objective == "clip" else "kl_beta"}
        for c in mine:
            for name, default in point_defaults.items():
                value = getattr(c.config, name)
                assert c.labels[name] == value
                assert value == default or c.labels["axis"] == name, c.name  # one axis at a time
        for name in swept - {"default"}:
            values = sorted(getattr(c.config, name) for c in mine if c.labels["axis"] in (name, "default"))
            assert tuple(values) == rc.AXIS[name].values, (mode, objective, policy, name)


def test_the_bases_are_the_failure_modules_own_set_ups(full):
    def point(name):
        return next(c for c in full.configurations if c.name == name)

    single = {c.name: c for c in failure_single_peak.plan(Options()).configurations}
    for objective in ("clip", "kl-forward", "kl-reverse"):
        for policy in ("gaussian", "beta", "discretized"):
            mine, theirs = point(f"single-peak_{objective}_{policy}_default"), single[f"{objective}_{policy}"]
            assert mine.config == theirs.config and dict(mine.env_params) == dict(theirs.env_params)
    double = {c.labels["policy"]: c for c in failure_double_peak.plan(Options()).configurations}
    assert point("double-peak_clip_beta_default").config == double["beta"].config
    assert point("double-peak_kl-reverse_beta_default").config == double["beta"].config.replace(objective="kl-reverse")
    assert point("double-peak_clip_beta_default").config.beta_bias_init == double["beta"].config.beta_bias_init
    discrete = failure_discrete.plan(Options(env_sets={"num_actions": "100"})).configurations
    assert point("discrete_kl-forward_softmax_default").config == next(
        c.config for c in discrete if c.labels["objective"] == "kl-forward"
    )
    assert all(c.env_params["num_actions"] == 100 for c in full.configurations if c.labels["mode"] == "discrete")
    assert point("single-peak_clip_gaussian_lr0.003").config == single["clip_gaussian"].config.replace(lr=0.003)
    assert point("double-peak_clip_gaussian_epochs40").config.epochs == 40


def test_one_program_per_failure_mode_and_epochs_value(full):
    programs = group_programs(full)
    assert len(programs) == 15
    by_mode = {}
    for p in programs:
        (mode,) = {c.labels["mode"] for c in p.configurations}
        by_mode.setdefault(mode, []).append(p.config.epochs)
        assert len({c.config.epochs for c in p.configurations}) == 1
    assert {m: sorted(e) for m, e in by_mode.items()} == {m: [1, 3, 10, 20, 40] for m in rc.MODES}
    # The default epochs' program holds every packed axis: single peak 9 lines x (1 + 4 + 5) points.
    sizes = {(c.labels["mode"], p.config.epochs): len(p.configurations) for p in programs for c in p.configurations[:1]}
    assert sizes[("single-peak", 10)] == 90 and sizes[("single-peak", 40)] == 9
    assert sizes[("double-peak", 20)] == 60 and sizes[("discrete", 10)] == 30


def test_quick_is_two_modes_two_values_four_seeds_four_programs():
    sweep = rc.plan(Options(quick=True))
    assert {c.labels["mode"] for c in sweep.configurations} == {"single-peak", "discrete"}
    assert {c.labels["policy"] for c in sweep.configurations} == {"gaussian", "softmax"}
    assert all(c.seeds == (0, 1, 2, 3) for c in sweep.configurations)
    assert len(group_programs(sweep)) == 4 and len(sweep.configurations) == 24
    assert sweep.metrics == rc.KEPT_METRICS


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "lr=0.01"], "--set lr=0.01 changes what range-considered sweeps"),
        (["--set", "epochs=5"], "--set epochs=5 changes what range-considered sweeps"),
        (["--set", "clip_eps=0.3"], "--set clip_eps=0.3 changes what"),
        (["--set", "kl_beta=1"], "--set kl_beta=1 changes what"),
        (["--set", "policy=beta"], "--set policy=beta changes what"),
        (["--set", "env.noise=0"], "--set env.noise=0 does not apply to range-considered"),
        (["--set", "iterations=0"], "iterations"),
    ],
)
def test_bad_input_is_one_line_and_exit_2_before_anything_runs(args, words, capsys, tmp_path):
    out = tmp_path / "never"
    assert cli_experiment.main(["range-considered", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "allowed" in err, err
    assert not out.exists()


# ---- claims on synthetic results ----------------------------------------------------------------


def synthetic(outcome):
    """The full plan with made-up final values: `outcome(configuration)` -> per-seed rewards [20]
    (continuous modes) or p(optimal) [20] (discrete)."""
    metrics = {}
    for c in rc.plan(Options()).configurations:
        final = np.asarray(outcome(c), np.float32)
        curve = np.repeat(final[:, None], 3, axis=1)
        if c.labels["mode"] == "discrete":
            metrics[c.name] = {"p_optimal": curve, "p_half": 1.0 - curve, "reward": curve}
        else:
            metrics[c.name] = {"reward": curve}
    sweep = rc.plan(Options())
    return SweepResult(sweep, metrics, {})


def base_outcome(c):
    """Clip fails everywhere it is claimed to (reward ~0, 4/20 converged); the KL penalties and Beta
    succeed (~1, 20/20)."""
    rng = np.random.default_rng(zlib.crc32(c.name.encode()))
    mode, objective = c.labels["mode"], c.labels["objective"]
    if mode == "discrete":
        return np.where(np.arange(20) < (4 if objective == "clip" else 20), 0.99, 0.1)
    if mode == "double-peak":
        level = 0.9 if c.labels["policy"] == "gaussian" else 1.06
    else:
        level = 0.0 if (objective == "clip" and c.labels["policy"] == "gaussian") else 0.95
    return level + 0.01 * rng.standard_normal(20)


def claim(claims, words):
    (found,) = [c for c in claims if all(w in c.what for w in words)]
    return found


def test_a_clip_that_fails_everywhere_agrees_and_breaks_nowhere():
    claims = rc.claims(synthetic(base_outcome))
    # single: clip 3 axes, 2 KLs x 3, Beta 3; double: clip 3, Beta 3; discrete: clip 3, 2 KLs x 3.
    assert len(claims) == 12 + 6 + 9
    assert all(c.agrees is True for c in claims), [c.what for c in claims if c.agrees is not True]
    c = claim(claims, ["single peak", "clip / gaussian's failure", "clip ε 0.05-0.5"])
    assert "holds at 5 of 5" in c.measured and "nowhere in the range" in c.measured
    c = claim(claims, ["100-arm", "kl-reverse / softmax's success", "KL β 0.1-10"])
    assert "holds at 5 of 5" in c.measured and "0.75" in c.tolerance


def test_a_clip_that_succeeds_at_small_eps_breaks_there_first_from_the_default():
    def outcome(c):
        small = c.labels["axis"] == "clip_eps" and c.labels["clip_eps"] <= 0.1
        if c.labels["mode"] == "single-peak" and c.labels["objective"] == "clip" and small:
            return np.full(20, 0.9) + 0.01 * np.arange(20) / 20
        return base_outcome(c)

    claims = rc.claims(synthetic(outcome))
    c = claim(claims, ["single peak", "clip / gaussian's failure", "clip ε"])
    assert c.agrees is False
    # Walking from the default 0.2 down, 0.1 is the first value at which it breaks (not 0.05).
    assert "below the default at 0.1" in c.measured and "above" not in c.measured
    assert "holds at 3 of 5" in c.measured and "0.05: 0.90" in c.note and "0.1: 0.90" in c.note
    # The other claims keep their verdicts; the lr claim of the same line does not see the eps axis.
    assert claim(claims, ["single peak", "clip / gaussian's failure", "learning rate"]).agrees is True


def test_a_value_whose_interval_straddles_the_threshold_is_unresolved_and_a_break_at_the_default_says_so():
    def outcome(c):
        if c.labels["mode"] == "discrete" and c.labels["objective"] == "kl-forward":
            if c.labels["axis"] == "kl_beta" and c.labels["kl_beta"] == 10.0:
                return np.where(np.arange(20) < 15, 0.99, 0.1)  # 15/20: Wilson [0.53, 0.89] straddles 0.75
            if c.labels["axis"] == "default":
                return np.where(np.arange(20) < 5, 0.99, 0.1)  # 5/20: [0.11, 0.47], below 0.75
        return base_outcome(c)

    claims = rc.claims(synthetic(outcome))
    c = claim(claims, ["100-arm", "kl-forward / softmax's success", "KL β"])
    assert c.agrees is False and "at the default KL β = 3" in c.measured and "unresolved at 10" in c.measured
    # The default point is shared: the lr and epochs claims break at the default too.
    assert "at the default" in claim(claims, ["100-arm", "kl-forward / softmax's success", "epochs"]).measured

    def straddles(c):
        if c.labels["mode"] == "discrete" and c.labels["objective"] == "kl-forward" and c.labels["axis"] == "kl_beta":
            return np.where(np.arange(20) < 15, 0.99, 0.1)
        return base_outcome(c)

    c = claim(rc.claims(synthetic(straddles)), ["100-arm", "kl-forward / softmax's success", "KL β"])
    assert c.agrees is None and "unresolved at 0.1, 0.3, 1, 10" in c.measured


def test_classify_and_breaks_at():
    assert rc.classify((0.1, 0.0, 0.49), 0.5, "fails") == "holds"
    assert rc.classify((0.6, 0.5, 0.7), 0.5, "fails") == "breaks"  # the threshold itself counts as success
    assert rc.classify((0.5, 0.4, 0.6), 0.5, "fails") == "unresolved"
    assert rc.classify((0.6, 0.5, 0.7), 0.5, "succeeds") == "holds"
    assert rc.classify((0.3, 0.2, 0.49), 0.5, "succeeds") == "breaks"
    values = [0.05, 0.1, 0.2, 0.3, 0.5]
    assert rc.breaks_at(values, ["breaks", "breaks", "holds", "holds", "breaks"], 0.2) == (0.1, 0.5)
    assert rc.breaks_at(values, ["holds"] * 5, 0.2) == (None, None)
    assert rc.breaks_at(values, ["holds", "holds", "breaks", "holds", "holds"], 0.2) == (0.2, 0.2)


def test_the_figure_and_tables_draw_every_mode_from_synthetic_results(tmp_path):
    result = synthetic(base_outcome)
    (png,) = rc.figures(result, tmp_path)
    assert png.stat().st_size > 50_000 and png.with_suffix(".svg").exists()
    text = rc.report_sections(result, tmp_path)
    for mode in rc.MODES.values():
        for axis in rc.AXES:
            assert f"### {mode.title}: {axis.label}" in text
    # The single peak's lr table: 6 values, 9 lines, the default in bold.
    table = text.split("### single peak (failure mode 1): learning rate")[1].split("###")[0]
    assert table.count("\n| ") == 7 and "| **0.1** |" in table and table.count(" / discretized") == 3


# ---- the --quick run end to end -------------------------------------------------------------------


@pytest.mark.slow
def test_quick_writes_report_figure_and_only_the_kept_metrics_and_replots_to_the_same_bytes(tmp_path, capsys):
    out = tmp_path / "quick"
    assert cli_experiment.main(["range-considered", "--quick", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "## Outcome along each hyperparameter" in report and "## Programs" in report
    assert "clip / gaussian's failure holds across clip ε 0.1-0.2" in report
    for suffix in ("png", "svg"):
        assert (out / f"range_considered.{suffix}").stat().st_size > 20_000
    data = json.loads((out / "sweep.json").read_text())
    assert data["metrics"] == list(rc.KEPT_METRICS) and len(data["configurations"]) == 24
    with np.load(out / "metrics" / "single-peak_clip_gaussian_default.npz") as f:
        assert set(f.files) == {"reward"}
        final = f["reward"][:, -1]
    with np.load(out / "metrics" / "discrete_kl-reverse_softmax_default.npz") as f:
        assert set(f.files) == {"reward", "p_optimal", "p_half"}
    assert final.shape == (4,) and final.mean() < 0.1  # failure mode 1: clip's Gaussian drifts off the peak
    summary = {c["name"]: c for c in json.loads((out / "summary.json").read_text())["configurations"]}
    assert summary["single-peak_clip_gaussian_default"]["final_reward"] == pytest.approx(float(np.mean(final)))
    assert "converged_rate" in summary["discrete_clip_softmax_default"]

    files = ("report.md", "range_considered.png", "range_considered.svg", "summary.json", "results.csv")
    assert cli_experiment.main(["--replot", str(out)]) == 0
    first = {name: (out / name).read_bytes() for name in files}
    assert cli_experiment.main(["--replot", str(out)]) == 0
    assert {name: (out / name).read_bytes() for name in files} == first
    # A rerun into the folder keeps every program (nothing compiled or run again).
    capsys.readouterr()
    assert cli_experiment.main(["range-considered", "--quick", "--out", str(out)]) == 0
    assert capsys.readouterr().out.count("done in an earlier run, kept") == 4
    assert load_sweep(out).sweep.metrics == rc.KEPT_METRICS


def test_a_diverged_seed_counts_as_reward_0_and_its_configuration_is_marked():
    def outcome(c):
        values = base_outcome(c)
        if c.name == "double-peak_clip_beta_lr1":
            values = np.where(np.arange(20) == 3, np.nan, values)
        return values

    result = synthetic(outcome)
    (c,) = result.select(mode="double-peak", objective="clip", policy="beta", axis="lr", lr=1.0)
    values = rc.outcome_values(result, c)
    assert values[3] == 0.0 and np.all(np.isfinite(values)) and values.mean() < 1.06 * 19 / 20 + 0.01
    result.timing[c.name] = {"stop_reason": "diverged", "iterations_done": 80}
    assert "(diverged: stopped at iteration 80)" in rc.report_sections(result, ".")
    # 19 of 20 at 1.06 and one at 0: mean ~1.007, its interval reaches below 1.0: unresolved there.
    claim_ = claim(rc.claims(result), ["double peak", "clip / beta's success", "learning rate"])
    assert claim_.agrees is None and "holds at 5 of 6" in claim_.measured and "unresolved at 1 (" in claim_.measured


# ---- MuJoCo (--tasks): the plan (nothing compiled) ---------------------------------------------------

PAPER_DEFAULTS = {"clip_eps": 0.2, "kl_beta": 3.0, "lr": 3e-4, "epochs": 10, "minibatch_size": 64}


@pytest.fixture(scope="module")
def mujoco():
    return rc.plan(Options(tasks=rc.MJX_TASKS))


def test_the_mujoco_axes_span_the_papers_ranges_log_spaced_with_the_preset_defaults():
    from ppo_jax.core.config import PRESETS

    paper = PRESETS["paper"]
    assert paper["batch_size"] // paper["minibatches"] == PAPER_DEFAULTS["minibatch_size"]
    assert {k: paper[k] for k in ("clip_eps", "kl_beta", "lr", "epochs")} == {
        k: v for k, v in PAPER_DEFAULTS.items() if k != "minibatch_size"
    }
    assert rc.MJX_AXIS["lr"].values == (1e-5, 3e-5, 1e-4, 3e-4, 5e-4)  # the table's 1e-5..5e-4
    assert rc.MJX_AXIS["epochs"].values == (1, 3, 10, 40)
    assert rc.MJX_AXIS["minibatch_size"].values == (32, 64, 128, 256, 512)
    for axis in rc.MJX_AXES:
        assert PAPER_DEFAULTS[axis.name] in axis.values, axis.name
        assert 4 <= len(axis.values) <= 5
        steps = np.diff(np.log10(axis.values))
        # Each step x1.5 to x4: log-spaced (a linear 1e-5..5e-4 would step 1e-5 -> 1.3e-4, x12).
        assert np.all(steps >= np.log10(1.49)) and np.all(steps <= np.log10(4.01)), axis.name
    assert [a.packed for a in rc.MJX_AXES] == [True, True, True, False, False]
    for size in rc.MJX_AXIS["minibatch_size"].values:
        assert paper["batch_size"] % size == 0


def test_the_mujoco_plan_is_the_paper_preset_one_axis_at_a_time_eps_under_clip_beta_under_kl(mujoco):
    from experiments import mujoco_appendix

    configurations = mujoco.configurations
    names = [c.name for c in configurations]
    assert len(names) == len(set(names)) == 3 * 64 and sum(len(c.seeds) for c in configurations) == 1920
    assert mujoco.final_window == 10 and mujoco.metrics == ("episode_return", "eval_return")
    appendix = {c.name: c for c in mujoco_appendix.plan(Options(tasks=rc.MJX_TASKS)).configurations}
    for c in configurations:
        assert c.seeds == tuple(range(10)) and c.config.iterations == 489 and c.config.batch_size == 2048
        assert c.config.num_envs == 32 and (c.config.eval_envs, c.config.num_evals) == (16, 1)
        assert c.config.minibatches * c.labels["minibatch_size"] == 2048  # the size is samples per minibatch
        for name, default in PAPER_DEFAULTS.items():
            value = c.labels[name]
            assert value == getattr(c.config, name)
            assert value == default or c.labels["axis"] == name, c.name  # one axis at a time
        # The default points are the appendix's own configurations (preset, evaluation, solver caps).
        if c.labels["axis"] == "default":
            theirs = appendix[f"{c.labels['task']}_{c.labels['policy']}-{c.labels['objective']}"]
            assert c.config == theirs.config and dict(c.env_params) == dict(theirs.env_params)
    hopper = next(c for c in configurations if c.name == "hopper_clip_gaussian_minibatch_size512")
    assert hopper.config.minibatches == 4 and hopper.env_params["solver_iterations"] == 2
    lines = {(c.labels["task"], c.labels["objective"], c.labels["policy"]) for c in configurations}
    assert lines == {(t, o, p) for t in rc.MJX_TASKS for o in ("clip", "kl-reverse") for p in ("gaussian", "beta")}
    for task, objective, policy in lines:
        mine = [c for c in configurations if c.labels["task"] == task and c.labels["policy"] == policy]
        mine = [c for c in mine if c.labels["objective"] == objective]
        swept = {c.labels["axis"] for c in mine}
        own = "clip_eps" if objective == "clip" else "kl_beta"
        assert swept == {"default", "lr", "epochs", "minibatch_size", own}
        for name in swept - {"default"}:
            values = sorted(c.labels[name] for c in mine if c.labels["axis"] in (name, "default"))
            assert tuple(values) == rc.MJX_AXIS[name].values, (task, objective, policy, name)
        assert len(mine) == 1 + 4 + 4 + 3 + 4


def test_a_mujoco_task_is_one_packed_program_and_one_per_other_epochs_or_minibatch_value(mujoco):
    programs = [p for p in group_programs(mujoco) if p.configurations[0].labels["task"] == "hopper"]
    assert len(programs) == 8
    shapes = sorted((p.config.epochs, p.config.minibatches, len(p.configurations)) for p in programs)
    assert shapes == [
        (1, 32, 4),
        (3, 32, 4),
        (10, 4, 4),
        (10, 8, 4),
        (10, 16, 4),
        (10, 32, 36),
        (10, 64, 4),
        (40, 32, 4),
    ]
    packed = next(p for p in programs if len(p.configurations) == 36)
    assert {c.labels["axis"] for c in packed.configurations} == {"default", "clip_eps", "kl_beta", "lr"}
    assert {c.config.policy for c in packed.configurations} == {"gaussian", "beta"}
    assert len(packed.seeds) == 360
    # The estimate: 8 programs of 489 iterations at 0.297 s (low), 12 such when scaled by SGD steps
    # (40 epochs: 4; minibatches of 32: 2), an estimate of 19-29 minutes.
    low, high = rc.estimated_seconds(mujoco, "hopper")
    assert low == pytest.approx(8 * 489 * 0.297) and high == pytest.approx(12 * 489 * 0.297)
    assert rc.estimated_seconds(mujoco, "ant") is None


def test_mujoco_quick_is_three_programs_around_the_quick_defaults():
    from experiments.mjx_sweep import QUICK_CONFIG, QUICK_ENV

    sweep = rc.plan(Options(quick=True, tasks=("inverted-pendulum",)))
    assert len(sweep.configurations) == 20 and len(group_programs(sweep)) == 3
    for c in sweep.configurations:
        assert c.seeds == (0, 1) and c.config.iterations == QUICK_CONFIG["iterations"] and c.config.eval_envs == 0
        assert c.env_params["episode_length"] == QUICK_ENV["episode_length"]
    assert {c.labels["epochs"] for c in sweep.configurations} == {1, 2}
    assert {c.labels["minibatch_size"] for c in sweep.configurations} == {8, 16}


def test_the_kind_of_the_set_up_makes_the_mujoco_part_an_mjx_experiment(mujoco, monkeypatch, tmp_path):
    import jax

    from ppo_jax.study import runner

    assert kind_of(rc, mujoco) == "mjx" and rc.KIND == "bandit"
    assert kind_of(rc, rc.plan(Options(quick=True))) == "bandit"
    assert kind_of(failure_discrete, mujoco) == "bandit"  # a module without kind(): its KIND
    assert description_of(rc, mujoco) == rc.MJX_DESCRIPTION
    seen = []

    def run_sweep(sweep, **kwargs):
        seen.append((kwargs["checkpoints_per_run"], kwargs["compile_processes"]))
        return SweepResult(dataclasses.replace(sweep, configurations=()), {}, {})

    monkeypatch.setattr(runner, "run_sweep", run_sweep)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    for i, extra in enumerate((["--tasks", "inverted-pendulum"], [])):
        args = ["range-considered", "--quick", *extra, "--no-figures", "--out", str(tmp_path / str(i))]
        assert cli_experiment.main(args) == 0
    # The MuJoCo part checkpoints during its runs and (on a GPU) compiles in processes; the bandits do neither.
    assert seen == [(CHECKPOINTS_PER_RUN, 20), (None, 0)]


@pytest.mark.parametrize(
    "args, words",
    [
        (["--tasks", "hoper"], "--tasks 'hoper' is not an MJX task"),
        (["--tasks", "hopper,discrete-bandit"], "--tasks 'discrete-bandit' is not an MJX task"),
        (["--tasks", "hopper", "--set", "minibatches=8"], "--set minibatches=... changes what this experiment"),
        (["--tasks", "hopper", "--set", "lr=0.001"], "--set lr=... changes what this experiment sweeps"),
        (["--tasks", "hopper", "--set", "batch_size=96"], "minibatch size 64 does not divide batch_size=96"),
    ],
)
def test_bad_mujoco_input_is_one_line_and_exit_2_before_anything_compiles(args, words, capsys, tmp_path):
    out = tmp_path / "never"
    assert cli_experiment.main(["range-considered", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "allowed" in err, err
    assert not out.exists()


def test_a_folder_of_the_bandits_refuses_the_mujoco_part(tmp_path, capsys):
    from ppo_jax.study.results_folder import save_sweep

    bandits = rc.plan(Options(quick=True))
    save_sweep(SweepResult(dataclasses.replace(bandits, configurations=()), {}, {}), tmp_path)
    args = ["range-considered", "--quick", "--tasks", "inverted-pendulum", "--out", str(tmp_path)]
    assert cli_experiment.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "another final-return window or other kept metrics" in err and len(err.splitlines()) == 1


# ---- MuJoCo: "the default values work well" on synthetic results ---------------------------------------

Z = np.random.default_rng(0).standard_normal(10)
Z = (Z - Z.mean()) / Z.std()  # mean 0, sd 1: a mean's 95% bootstrap interval is about +-12 at sd 20


def mjx_synthetic(sweep, outcome, iterations=lambda c: c.config.iterations):
    """`sweep` with made-up training curves: `outcome(configuration)` -> per-seed final returns [10]
    (None: not run), flat over `iterations(configuration)` iterations."""
    metrics = {}
    for c in sweep.configurations:
        final = outcome(c)
        if final is not None:
            metrics[c.name] = {"episode_return": np.repeat(np.asarray(final)[:, None], iterations(c), axis=1)}
    ran = dataclasses.replace(sweep, configurations=tuple(c for c in sweep.configurations if c.name in metrics))
    return SweepResult(ran, metrics, {})


def mjx_outcome(c):
    """Hopper and Walker2d; the default 1000, every other value 900, sd 20 over seeds; but:
    hopper clip / gaussian at lr 1e-4 returns 1015 (best; intervals overlap, though the default's
    mean lies below the best's interval), hopper clip / beta at 3 epochs 1040 (intervals apart),
    hopper kl-reverse / beta at minibatch size 512 not run, walker2d clip / gaussian at eps 0.5 cut
    short (below), walker2d kl-reverse / beta diverges at the default (a seed's NaN)."""
    task, line, axis = c.labels["task"], (c.labels["objective"], c.labels["policy"]), c.labels["axis"]
    if task == "halfcheetah" or c.name == "hopper_kl-reverse_beta_minibatch_size512":
        return None
    level = 1000.0 if axis == "default" else 900.0
    if (task, line, axis) == ("hopper", ("clip", "gaussian"), "lr") and c.labels["lr"] == 1e-4:
        level = 1015.0
    if (task, line, axis) == ("hopper", ("clip", "beta"), "epochs") and c.labels["epochs"] == 3:
        level = 1040.0
    values = level + 20.0 * Z
    if (task, line, axis) == ("walker2d", ("kl-reverse", "beta"), "default"):
        values[4] = np.nan
    return values


def mjx_iterations(c):
    cut = c.labels["task"] == "walker2d" and c.name.endswith("clip_gaussian_clip_eps0.5")
    return 100 if cut else c.config.iterations


@pytest.fixture(scope="module")
def mjx_result(mujoco):
    return mjx_synthetic(mujoco, mjx_outcome, mjx_iterations)


def test_the_default_works_well_where_its_interval_meets_the_best_values_and_not_where_it_lies_below(mjx_result):
    claims = rc.claims(mjx_result)
    # 16 per task measured (2 families x (clip: eps, lr, epochs, minibatch; kl-reverse: beta, lr, ...)), and
    # the task not run.
    assert len(claims) == 2 * 16 + 1
    assert claims[-1].what == "tasks not run yet: halfcheetah" and claims[-1].agrees is None
    overlap = claim(claims, ["hopper: clip / gaussian", "policy learning rate"])
    assert (
        overlap.agrees is True
        and "best 0.0001: 1015" in overlap.measured
        and "default 0.0003: 1000" in overlap.measured
    )
    apart = claim(claims, ["hopper: clip / beta", "epochs"])
    assert apart.agrees is False and "best 3: 1040" in apart.measured and "lies below" in apart.note
    best = claim(claims, ["hopper: kl-reverse / gaussian", "KL β"])
    assert best.agrees is True and best.measured.startswith("default 3: 1000") and best.measured.endswith("the best")
    assert "range considered 0.1-10" in best.paper
    missing = claim(claims, ["hopper: kl-reverse / beta", "minibatch size"])
    assert missing.agrees is None and missing.measured == "not measured (512 not run)"
    assert missing.what == "hopper: kl-reverse / beta, minibatch size 32-512: the default works well"
    assert claim(claims, ["hopper: kl-reverse / beta", "epochs"]).agrees is True  # its other axes ran
    cut = claim(claims, ["walker2d: clip / gaussian", "clip ε"])
    assert cut.agrees is None and cut.measured == "not measured (0.5 cut short)"
    diverged = [c for c in claims if "walker2d: kl-reverse / beta" in c.what]
    assert len(diverged) == 4 and all(c.agrees is False and "diverged" in c.note for c in diverged)
    # Everything else: the default (1000) is the best (900 elsewhere).
    rest = [c for c in claims[:-1] if c not in (overlap, apart, missing, cut, *diverged)]
    assert len(rest) == 32 - 8 and all(c.agrees is True and c.measured.endswith("the best") for c in rest)


def test_default_claim_rule_at_its_edges(mujoco):
    hopper = dataclasses.replace(mujoco, configurations=tuple(rc.sweep_task(mujoco, "hopper")))

    def verdict(best_level):
        def outcome(c):
            level = 1000.0 if c.labels["axis"] == "default" else 900.0
            if c.name == "hopper_clip_gaussian_epochs3":
                level = best_level
            return level + 20.0 * Z

        return claim(rc.claims(mjx_synthetic(hopper, outcome)), ["hopper: clip / gaussian", "epochs"])

    # The default's upper bound (~1012) against the best's lower bound (best - ~12).
    assert verdict(1020.0).agrees is True and verdict(1024.0).agrees is True and verdict(1026.0).agrees is False
    assert "best 3: 1026" in verdict(1026.0).measured
    tie = verdict(1000.0)  # epochs 3 ties the default: the default is the best
    assert tie.agrees is True and tie.measured.endswith("the best") and tie.measured.startswith("default 10:")


def test_the_mujoco_figure_and_tables_draw_from_synthetic_results(mjx_result, tmp_path):
    (png,) = rc.figures(mjx_result, tmp_path)
    assert png.name == "range_considered_mujoco.png" and png.stat().st_size > 50_000
    assert png.with_suffix(".svg").exists()
    text = rc.report_sections(mjx_result, tmp_path)
    for task in ("hopper", "walker2d"):
        for axis in rc.MJX_AXES:
            assert f"### {task}: {axis.label}" in text
    assert "### halfcheetah" not in text
    table = text.split("### hopper: minibatch size")[1].split("###")[0]
    assert table.count("\n| ") == 6 and "| **64** |" in table and table.count("kl-reverse / ") == 2
    assert "| 512 | 900 [" in table and table.rstrip().endswith("| - |")  # kl-reverse / beta's 512 did not run
    assert "(cut short at iteration 100 of 489)" in text
    assert "| hopper | 8 | 630 | 0.297 (measured" in text and "| 19-29 |" in text  # 63 configurations ran
    assert rc.MJX_DESCRIPTION in report_text(rc, mjx_result, [png], tmp_path)


# ---- MuJoCo: the --quick run end to end -------------------------------------------------------------


@pytest.mark.slow
def test_mujoco_quick_runs_end_to_end_and_a_rerun_keeps_its_programs(tmp_path, capsys):
    out = tmp_path / "mjx"
    args = ["range-considered", "--quick", "--tasks", "inverted-pendulum", "--out", str(out)]
    assert cli_experiment.main(args) == 0
    report = (out / "report.md").read_text()
    assert rc.MJX_DESCRIPTION in report and "## Final return along each hyperparameter" in report
    assert "inverted-pendulum: clip / gaussian, clip ε 0.1-0.2: the default works well" in report
    assert "## What it cost" in report and "quick plumbing run" in report
    for suffix in ("png", "svg"):
        assert (out / f"range_considered_mujoco.{suffix}").stat().st_size > 20_000
    data = json.loads((out / "sweep.json").read_text())
    assert data["final_window"] == 10 and data["metrics"] == list(rc.MJX_KEPT_METRICS)
    assert len(data["configurations"]) == 20
    with np.load(out / "metrics" / "inverted-pendulum_kl-reverse_beta_epochs1.npz") as f:
        assert set(f.files) == {"episode_return"}  # no evaluation in quick mode
        assert f["episode_return"].shape == (2, 3) and np.all(np.isfinite(f["episode_return"]))
    capsys.readouterr()
    assert cli_experiment.main(args) == 0
    assert capsys.readouterr().out.count("done in an earlier run, kept") == 3
