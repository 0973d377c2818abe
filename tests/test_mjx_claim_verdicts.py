"""The MuJoCo claims' verdicts (ppo_jax.study.tasks, mujoco_appendix) and report.md's "Where the numbers differ".

Every sweep here is built by hand: fixed per-seed returns, nothing compiled. A curve starts at 0
and holds its final value over the last FINAL_WINDOW iterations, so a task's score range is its
best mean final return and the margin is 5% of that.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

from experiments import (
    advantage_distribution,
    advantage_normalization,
    beta_vs_gaussian,
    clip_vs_kl,
    kl_direction,
    kl_symmetry,
    mujoco_appendix,
)
from experiments.mjx_sweep import FINAL_WINDOW, PAPER_TASKS
from ppo_jax.core.config import PPOConfig
from ppo_jax.io.stats import bootstrap_difference_ci as difference_ci
from ppo_jax.study.report import Claim, differ_lines, report_text
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult
from ppo_jax.study.tasks import (
    AT_LEAST,
    BETTER,
    COMPARABLE,
    EITHER,
    WORSE,
    compare_claims,
    most_tasks,
    score_range,
    some_each_way,
    verdict,
)

ITERATIONS = 100  # >= 50: not a quick run, so no "budget" row
CEILING = [1000.0, 1000.0000061, 1000.0, 1000.0, 1000.0000061]  # float32 noise at inverted-pendulum's cap


def curves(finals, iterations: int = ITERATIONS) -> np.ndarray:
    """[seeds, iterations] returns: 0 at first, each seed's final value over the last FINAL_WINDOW."""
    finals = np.asarray(finals, np.float64)
    out = np.zeros((finals.size, iterations))
    out[:, -FINAL_WINDOW:] = finals[:, None]
    return out


def sweep_result(runs, label: str = "policy", done: dict | None = None) -> SweepResult:
    """{(task, value of `label`): per-seed final returns} -> a SweepResult; `done`: iterations run
    for the runs cut short."""
    configurations, metrics = [], {}
    for (task, value), finals in runs.items():
        name = f"{task}_{value}"
        seeds = tuple(range(len(finals)))
        configurations.append(
            Configuration(name, {"task": task, label: value}, task, {}, PPOConfig(iterations=ITERATIONS), seeds)
        )
        metrics[name] = {"episode_return": curves(finals, (done or {}).get((task, value), ITERATIONS))}
    return SweepResult(Sweep("test", tuple(configurations), final_window=FINAL_WINDOW), metrics, {})


def pair(a_finals, b_finals, task: str = "inverted-pendulum") -> SweepResult:
    return sweep_result({(task, "a"): a_finals, (task, "b"): b_finals})


def rows(result: SweepResult, relation: str, paper=None) -> list[Claim]:
    return compare_claims(result, "policy", "a", "b", "the paper's statement", relation, paper, paper_tasks=PAPER_TASKS)


# ---- one task ------------------------------------------------------------------------------------


def test_a_tie_at_a_ceiling_is_comparable_and_at_least_but_not_a_gain():
    # Both at 1000 up to float noise: >= of the means would be decided by that noise.
    tie = pair(CEILING, CEILING[::-1])
    assert score_range(tie, "inverted-pendulum") == pytest.approx(1000.0)  # from the curve, not the spread
    for relation, expected in ((COMPARABLE, True), (AT_LEAST, True), (BETTER, False), (WORSE, False)):
        task, count = rows(tie, relation)
        assert task.agrees is expected, (relation, task)
        assert "m = 50 (5% of the score range 1000)" in task.tolerance
        assert task.measured.endswith("a - b 0 [0, 0]")  # no "-0"
        assert count.measured == ("1 of 1" if expected else "0 of 1 (1 differ, 0 not resolved)")
        assert count.agrees is expected
    # a ahead by float noise alone: the CI lies above 0, yet within the margin: no gain.
    assert rows(pair([1000.0000061] * 5, CEILING), BETTER)[0].agrees is False


def test_a_clearly_worse_a_differs_from_at_least_and_comparable():
    worse = pair([600.0, 620.0, 640.0, 610.0, 630.0], [1000.0, 990.0, 1010.0, 1000.0, 995.0])
    for relation in (AT_LEAST, COMPARABLE, BETTER):
        assert rows(worse, relation)[0].agrees is False, relation
    assert rows(worse, WORSE)[0].agrees is True  # b better: the mirror holds


def test_overlapping_noisy_runs_are_at_least_and_comparable_but_no_resolved_gain():
    noisy = pair([800.0, 900.0, 1000.0, 700.0, 950.0], [850.0, 950.0, 900.0, 1000.0, 750.0])
    low, high = difference_ci([800.0, 900.0, 1000.0, 700.0, 950.0], [850.0, 950.0, 900.0, 1000.0, 750.0])[1:]
    assert low < -50 < 50 < high  # spans both margins
    assert rows(noisy, AT_LEAST)[0].agrees is True
    assert rows(noisy, COMPARABLE)[0].agrees is True
    assert rows(noisy, BETTER)[0].agrees is None  # not resolved by these seeds
    assert rows(noisy, BETTER)[1].measured == "0 of 1 (0 differ, 1 not resolved)"
    assert rows(noisy, BETTER)[1].agrees is None


def test_a_clear_gain_is_better_and_not_comparable():
    gain = pair([900.0, 920.0, 880.0, 910.0, 890.0], [500.0, 520.0, 480.0, 510.0, 490.0])
    assert rows(gain, BETTER)[0].agrees is True and rows(gain, AT_LEAST)[0].agrees is True
    assert rows(gain, COMPARABLE)[0].agrees is False


def test_verdict_rules_on_fixed_intervals():
    m = 50.0
    assert verdict(-60, -55, AT_LEAST, m) is False and verdict(-60, -40, AT_LEAST, m) is True
    assert verdict(51, 80, COMPARABLE, m) is False and verdict(49, 80, COMPARABLE, m) is True
    assert verdict(-80, -51, COMPARABLE, m) is False
    assert verdict(10, 40, BETTER, m) is False  # resolved, but below the margin: no gain that matters
    assert verdict(10, 60, BETTER, m) is True and verdict(-10, 60, BETTER, m) is None
    assert verdict(-80, -10, WORSE, m) is True and verdict(-40, -10, WORSE, m) is False
    assert verdict(-60, 10, WORSE, m) is None
    assert verdict(float("nan"), 1.0, AT_LEAST, m) is None and verdict(-1000, 1000, EITHER, m) is None
    with pytest.raises(ValueError, match="relation '=>' is invalid"):
        verdict(0, 0, "=>", m)


def test_the_difference_ci_is_reproducible_and_exact_for_ties():
    a, b = [1.0, 2.0, 3.0, 4.0], [0.0, 5.0, 1.0]
    assert difference_ci(a, b) == difference_ci(a, b)
    assert difference_ci([7.0, 7.0], [7.0, 7.0, 7.0]) == (0.0, 0.0, 0.0)
    mean, low, high = difference_ci(a, b)
    assert mean == pytest.approx(2.5 - 2.0) and low < mean < high


def test_a_run_cut_short_keeps_its_verdict_at_the_iterations_done():
    # a stopped after 60 iterations, at 5 then; b's curve holds 1 until it jumps to 900 in its last 10.
    cut = sweep_result({("hopper", "a"): [5.0, 5.0], ("hopper", "b"): [900.0, 900.0]}, done={("hopper", "a"): 60})
    b = cut.metrics["hopper_b"]["episode_return"]
    b[:, :-FINAL_WINDOW] = 1.0
    task = rows(cut, AT_LEAST)[0]
    assert task.what.endswith("(at iteration 60 of 100: cut short)") and "verdict at iteration 60" in task.tolerance
    assert task.agrees is True and task.measured.endswith("a - b 4 [4, 4]")  # b at iteration 60: 1, not 900


def test_a_seed_that_is_not_finite_gives_no_verdict():
    task = rows(pair([1000.0, float("nan")], [1000.0, 1000.0]), COMPARABLE)[0]
    assert task.agrees is None and "not finite" in task.tolerance


# ---- across tasks --------------------------------------------------------------------------------


def test_most_tasks_counts_agreeing_tasks_and_waits_for_unresolved_ones():
    assert most_tasks([True, True, False]) is True
    assert most_tasks([True, False]) is False  # half is not most
    assert most_tasks([True, None, False]) is None  # the unresolved one could make it 2 of 3
    assert most_tasks([True, False, False, None]) is False  # at best 2 of 4
    assert most_tasks([]) is None


def test_some_each_way_needs_one_resolved_task_each_way():
    assert some_each_way([True, False], [False, True], every_task=False) is True
    assert some_each_way([False] * 8, [True] + [False] * 7, every_task=True) is False  # never helps
    assert some_each_way([False] * 8, [True] + [False] * 7, every_task=False) is None  # tasks still to run
    assert some_each_way([None] + [False] * 7, [True] + [False] * 7, every_task=True) is None


def test_the_count_claim_counts_per_task_verdicts_not_raw_means():
    # kl-direction on a ceiling where reverse's mean is below forward's by float noise: "0 of 1" before.
    result = sweep_result(
        {
            ("inverted-pendulum", f"{p}-{o}"): CEILING[::-1] if o == "kl-reverse" else [1000.0000061] * 5
            for p in ("gaussian", "beta")
            for o in ("kl-forward", "kl-reverse")
        },
        label="variant",
    )
    claims = kl_direction.claims(result)
    assert [c.measured for c in claims if c.what.startswith("tasks where")] == ["1 of 1", "1 of 1"]
    assert all(c.agrees is True for c in claims)
    assert "more than half of the 1 task(s) measured so far (of the paper's 8)" in claims[1].tolerance


def test_a_paper_exception_is_checked_with_its_own_relation():
    # clip-vs-kl: KL >= clip except on Humanoid, where clip is better.
    result = sweep_result(
        {
            ("inverted-pendulum", "kl-reverse"): CEILING,
            ("inverted-pendulum", "clip"): CEILING,
            ("humanoid", "kl-reverse"): [300.0, 320.0, 310.0],
            ("humanoid", "clip"): [600.0, 620.0, 610.0],
        },
        label="objective",
    )
    pendulum, humanoid, count = clip_vs_kl.claims(result)
    assert pendulum.agrees is True and humanoid.agrees is True and "kl-reverse < clip" in humanoid.tolerance
    assert count.what == "tasks where kl-reverse >= clip (humanoid: kl-reverse < clip), per-task verdicts"
    assert count.measured == "2 of 2" and count.agrees is True


def test_a_tie_on_humanoid_differs_from_the_papers_gain_for_beta():
    # The paper reads Humanoid as a gain (~2x): a tie there differs, while a tie elsewhere agrees.
    tie = [400.0, 410.0, 390.0]
    result = sweep_result({(t, p): tie for t in ("humanoid", "hopper") for p in ("beta", "gaussian")})
    humanoid, hopper, count = beta_vs_gaussian.claims(result)
    assert humanoid.agrees is False and hopper.agrees is True
    assert count.measured == "1 of 2 (1 differ, 0 not resolved)" and count.agrees is False


def test_reward_scaling_must_help_where_the_paper_says_it_matters_most():
    from experiments import reward_scaling

    tie = [400.0, 410.0, 390.0]
    result = sweep_result(
        {(t, s): tie for t in ("hopper", "swimmer") for s in ("return-std", "constant", "none")}, "scaling"
    )
    claims = {c.what: c for c in reward_scaling.claims(result)}
    assert claims["hopper: final return, return-std vs none"].agrees is False  # a tie is no help
    assert claims["swimmer: final return, return-std vs none"].agrees is True  # no worse is enough there
    assert claims["hopper: final return, constant vs return-std"].agrees is True


def test_helps_some_tasks_hurts_others_is_checked_across_tasks():
    def claims(helps: list[str], hurts: list[str], ties: list[str]):
        runs = {}
        for task in helps + hurts + ties:
            on, off = ([900.0, 910.0], [500.0, 510.0]) if task in helps else ([500.0, 510.0], [900.0, 910.0])
            runs[(task, "on")], runs[(task, "off")] = (on, off) if task not in ties else (CEILING, CEILING)
        return advantage_normalization.claims(sweep_result(runs, label="normalized"))

    *per_task, count = claims(["hopper"], ["walker2d"], [])
    assert [c.agrees for c in per_task] == [None, None] and per_task[0].measured.endswith(": helps")
    assert count.measured == "helps on 1, hurts on 1 of 2" and count.agrees is True
    assert claims(["hopper"], [], ["walker2d"])[-1].agrees is None  # six tasks still to run
    everywhere = claims(["hopper"], [], [t for t in PAPER_TASKS if t != "hopper"])
    assert everywhere[1].measured.endswith(": no gain of m either way") and everywhere[-1].agrees is False


# ---- the appendix's probabilities of improvement -------------------------------------------------


@pytest.mark.parametrize(
    "reading, ci, expected",
    [
        ("> 0.5", (0.55, 0.8), True),
        ("> 0.5", (0.2, 0.45), False),
        ("> 0.5", (0.35, 0.7), None),
        ("~0.5", (0.35, 0.65), True),
        ("~0.5", (0.55, 0.9), False),
        ("~0.5", (0.1, 0.49), False),
    ],
)
def test_probability_of_improvement_verdicts(reading, ci, expected):
    assert mujoco_appendix.probability_verdict(*ci, reading) is expected


def probability_table(tasks, beta_kl, gaussian_kl) -> dict:
    """An aggregate table as aggregate_scores_table gives it: P(Beta clip > Gaussian clip) 0.7
    [0.6, 0.8], and the two KL pairs' (p, ci95)."""
    return {
        "tasks": list(tasks),
        "probability_of_improvement": {
            "beta-clip vs gaussian-clip": {"p": 0.7, "ci95": [0.6, 0.8]},
            "beta-kl-reverse vs beta-clip": {"p": beta_kl[0], "ci95": list(beta_kl[1])},
            "gaussian-kl-reverse vs gaussian-clip": {"p": gaussian_kl[0], "ci95": list(gaussian_kl[1])},
        },
    }


def test_the_appendix_gives_its_probability_claims_verdicts(monkeypatch):
    table = probability_table(["hopper", "walker2d"], (0.3, (0.2, 0.4)), (0.5, (0.4, 0.6)))
    monkeypatch.setattr(mujoco_appendix, "aggregate_scores_table", lambda result: table)
    variants = [labels["variant"] for labels, _ in mujoco_appendix.VARIANTS]
    result = sweep_result({(t, v): [1.0, 2.0, 3.0] for t in table["tasks"] for v in variants}, label="variant")
    claims = mujoco_appendix._aggregate_claims(result)
    assert [c.agrees for c in claims] == [True, False, True]
    assert claims[0].tolerance.startswith("agrees if the 95% CI lies above 0.5")
    assert claims[1].tolerance == "agrees if the 95% CI holds 0.5"
    # The note (shown where a claim differs) gives each task's P: equal runs tie at 0.5.
    assert claims[1].note == "P(beta-kl-reverse > beta-clip) per task: hopper 0.50, walker2d 0.50."


def test_a_tasks_probability_of_improvement_is_mann_whitneys_u_over_the_pairs():
    from scipy.stats import mannwhitneyu

    rng = np.random.default_rng(3)
    x, y = rng.normal(1.0, 1.0, 7), np.append(rng.normal(0.0, 1.0, 5), 0.25)
    x[0] = 0.25  # one tie, counted a half
    u = mannwhitneyu(x, y).statistic
    assert mujoco_appendix.task_probability(x, y) == pytest.approx(u / (x.size * y.size))
    assert mujoco_appendix.task_probability([1000.0000061] * 2, [1000.0] * 3) == 0.5  # float noise ties


def test_the_appendix_names_humanoid_as_the_papers_exception_where_kl_falls_behind_clip(monkeypatch):
    table = probability_table(["humanoid", "hopper"], (0.25, (0.2, 0.3)), (0.25, (0.2, 0.3)))
    monkeypatch.setattr(mujoco_appendix, "aggregate_scores_table", lambda result: table)
    variants = [labels["variant"] for labels, _ in mujoco_appendix.VARIANTS]
    finals = {v: [1.0, 2.0] for v in variants} | {"beta-kl-reverse": [0.0, 0.5], "gaussian-kl-reverse": [0.0, 0.5]}
    result = sweep_result(
        {(t, v): finals[v] if t == "humanoid" else [1.0, 2.0] for t in table["tasks"] for v in variants},
        label="variant",
    )
    without = probability_table(["hopper"], (0.5, (0.3, 0.7)), (0.6, (0.45, 0.8)))
    monkeypatch.setattr(mujoco_appendix, "probability_without", lambda result, task: without)
    beta_vs_gaussian, beta_kl, beta_kl_without, gaussian_kl, gaussian_kl_without = mujoco_appendix._aggregate_claims(
        result
    )
    assert beta_kl.note.startswith("P(beta-kl-reverse > beta-clip) per task: humanoid 0.00, hopper 0.50.")
    assert "excepts Humanoid" in beta_kl.note and "excepts Humanoid" in gaussian_kl.note
    assert "excepts" not in beta_vs_gaussian.note
    # Beside each KL pair's pre-registered verdict (differs: 0.25 [0.2, 0.3]), the same test without Humanoid.
    assert (beta_kl.agrees, gaussian_kl.agrees) == (False, False)
    assert beta_kl_without.what == (
        "P(beta-kl-reverse > beta-clip) across 1 task(s) without humanoid (the paper's exception), final return"
    )
    assert (beta_kl_without.measured, beta_kl_without.agrees) == ("0.50 [0.30, 0.70]", True)
    assert gaussian_kl_without.what.startswith("P(gaussian-kl-reverse > gaussian-clip) across 1 task(s) without")
    assert gaussian_kl_without.agrees is True and "second reading" in gaussian_kl_without.note


def test_the_probability_without_humanoid_leaves_out_its_column_only():
    """KL reverse loses every run on humanoid and wins every run on hopper and walker2d: across the
    three tasks P(KL > clip) is 2/3, without humanoid 1 (rliable's estimate, its CI degenerate)."""
    pytest.importorskip("rliable")
    variants = [labels["variant"] for labels, _ in mujoco_appendix.VARIANTS]
    tasks = ("humanoid", "hopper", "walker2d")
    finals = {
        (t, v): ([0.0, 1.0] if t == "humanoid" else [5.0, 6.0]) if v.endswith("kl-reverse") else [2.0, 3.0]
        for t in tasks
        for v in variants
    }
    result = sweep_result(finals, label="variant")
    whole = mujoco_appendix.aggregate_scores_table(result)["probability_of_improvement"]
    without = mujoco_appendix.probability_without(result, "humanoid")
    assert without["tasks"] == ["hopper", "walker2d"]
    for pair in ("beta-kl-reverse vs beta-clip", "gaussian-kl-reverse vs gaussian-clip"):
        assert whole[pair]["p"] == pytest.approx(2 / 3)
        assert without["probability_of_improvement"][pair] == {"p": 1.0, "ci95": [1.0, 1.0]}
    assert mujoco_appendix.probability_without(result, "reacher") is None  # not among the tasks


def test_the_appendix_over_tied_runs_agrees_where_a_tie_bears_the_paper_out(monkeypatch):
    monkeypatch.setattr(mujoco_appendix, "aggregate_scores_table", lambda result: None)
    variants = [labels["variant"] for labels, _ in mujoco_appendix.VARIANTS]
    result = sweep_result({("inverted-pendulum", v): CEILING for v in variants}, label="variant")
    claims = mujoco_appendix.claims(result)
    unchecked = [c.what for c in claims if c.agrees is None]
    assert all(c.agrees is not False for c in claims), [c for c in claims if c.agrees is False]
    assert unchecked == [
        # These runs recorded no advantage histogram (nor could one task settle the ranking).
        f"reward-scaling: {advantage_distribution.RANKING_WHAT}",
        "advantage-normalization: inverted-pendulum: final return, on vs off",
        "advantage-normalization: tasks where on helps / hurts against off",
        # Nor KLs.
        "kl-symmetry: corr(log KL(old||new), log KL(new||old)), inverted-pendulum / gaussian",
        "kl-symmetry: corr(log KL(old||new), log KL(new||old)), inverted-pendulum / beta",
        "kl-symmetry: corr(log KL(old||new), log KL(new||old)), task / policy pairs with >= 0.9",
        "tasks not run yet: " + ", ".join(t for t in PAPER_TASKS if t != "inverted-pendulum"),
        "across tasks (rliable)",
    ]


def test_runs_tied_at_a_ceiling_up_to_float_noise_tie_in_the_probability_of_improvement():
    """P(X > Y) counts a tie as half: seeds at 1000.0000061 against 1000.0 are ties, not wins, so
    every pair of variants tied at inverted-pendulum's cap has P = 0.5 with no spread at all."""
    pytest.importorskip("rliable")
    variants = [labels["variant"] for labels, _ in mujoco_appendix.VARIANTS]
    noisy = {v: CEILING if i % 2 else CEILING[::-1] for i, v in enumerate(variants)}
    table = mujoco_appendix.aggregate_scores_table(
        sweep_result({("inverted-pendulum", v): noisy[v] for v in variants}, label="variant")
    )
    for pair_name, value in table["probability_of_improvement"].items():
        assert value["p"] == 0.5 and list(value["ci95"]) == [0.5, 0.5], pair_name


# ---- KL symmetry on the MuJoCo tasks -------------------------------------------------------------


def kl_runs(kls: dict) -> SweepResult:
    """{(task, policy): (KL(old||new), KL(new||old)), each [seeds, iterations]} -> a SweepResult."""
    result = sweep_result({key: [0.0] * np.shape(pair[0])[0] for key, pair in kls.items()})
    for (task, policy), (forward, reverse) in kls.items():
        result.metrics[f"{task}_{policy}"].update(kl_old_new=np.asarray(forward), kl_new_old=np.asarray(reverse))
    return result


def test_kl_symmetry_on_the_mujoco_tasks_is_checked_per_task_and_policy_and_counted():
    rng = np.random.default_rng(0)
    kl = np.exp(rng.normal(-6, 2, (5, 200)))  # spans decades, as an update's KL does
    nearly = kl * np.exp(rng.normal(0, 0.5, kl.shape))
    result = kl_runs(
        {
            ("hopper", "gaussian"): (kl, nearly),
            ("hopper", "beta"): (kl, np.exp(rng.normal(-6, 2, kl.shape))),  # unrelated directions
            ("humanoid", "gaussian"): (kl, kl),
        }
    )
    gaussian, beta, humanoid, count = kl_symmetry.claims(result)
    assert gaussian.what.endswith("hopper / gaussian") and gaussian.agrees is True
    expected = np.corrcoef(np.log(kl).ravel(), np.log(nearly).ravel())[0, 1]  # about 0.97
    assert float(gaussian.measured.split()[0]) == pytest.approx(expected, abs=5e-4) and expected < 0.99
    assert beta.agrees is False and abs(float(beta.measured.split()[0])) < 0.1
    assert humanoid.measured.startswith("1.000") and humanoid.agrees is True
    assert count.measured == "2 of 3" and count.agrees is True
    assert list(kl_symmetry.panels(result)) == ["hopper", "humanoid"]  # a panel per task, both policies in it


def test_kl_symmetry_without_logged_kls_is_not_measured_and_draws_nothing(tmp_path):
    result = sweep_result({("hopper", "gaussian"): [1.0, 2.0], ("hopper", "beta"): [1.0, 2.0]})
    claims = kl_symmetry.claims(result)
    assert [c.agrees for c in claims] == [None, None, None]
    assert claims[0].measured.startswith("not measured") and claims[-1].measured == "0 of 0"
    assert kl_symmetry.figures(result, tmp_path) == []


def test_the_kl_symmetry_figures_svg_holds_its_point_clouds_as_an_image(tmp_path):
    """The appendix's 16 clouds of ~5,000 points made an 8.6 MB SVG as vectors; here 2 x 20,000."""
    rng = np.random.default_rng(1)
    kl = np.exp(rng.normal(-6, 2, (10, 2000)))
    result = kl_runs(
        {("hopper", policy): (kl, kl * np.exp(rng.normal(0, 0.3, kl.shape))) for policy in ("gaussian", "beta")}
    )
    (png,) = kl_symmetry.figures(result, tmp_path)
    svg = png.with_suffix(".svg")
    assert svg.stat().st_size < 300_000 and "<image" in svg.read_text()


# ---- report.md's "Where the numbers differ" ------------------------------------------------------


def claim(agrees, measured: str = "1 [0, 2]", paper: str = "1") -> Claim:
    return Claim(f"claim {agrees} {measured}", paper, measured, agrees, "tolerance")


def test_differ_lines_say_what_was_checked():
    assert differ_lines([claim(True), claim(True)]) == ["Nowhere beyond the stated tolerances."]
    assert differ_lines([claim(True), claim(None, "not measured"), claim(None)]) == [
        "None of the 1 claims checked differs beyond its tolerance; 2 of the 3 claims have no verdict (-): "
        "1 not measured, 1 not resolved by these runs or not checkable yet."
    ]
    assert differ_lines([claim(None), claim(None, paper="-")]) == [
        "Nothing was checked: 2 of the 2 claims have no verdict (-): 1 with no paper figure to test, "
        "1 not resolved by these runs or not checkable yet."
    ]
    lines = differ_lines([claim(False), claim(True), claim(None, "not measured")])
    assert lines[0].startswith("- **claim False 1 [0, 2]**: paper 1, measured 1 [0, 2]. Reason not known.")
    assert lines[1] == "- 1 of the 3 claims have no verdict (-): 1 not measured."


def test_the_report_no_longer_reads_as_all_agreed_when_nothing_was_checked(tmp_path):
    module = types.SimpleNamespace(DESCRIPTION="d", claims=lambda result: [claim(None), claim(None, "not measured")])
    text = report_text(module, pair(CEILING, CEILING), [], tmp_path)
    section = text.split("## Where the numbers differ")[1].split("## Figures")[0]
    assert "Nowhere beyond" not in section and "Nothing was checked: 2 of the 2 claims have no verdict" in section


def test_a_resumed_runs_compile_processes_add_up_over_its_calls():
    from ppo_jax.study.runner import precompile_record

    first = precompile_record({"seconds": 88.0, "ok": True}, None)
    assert first == {"seconds": 88.0, "ok": True, "total_seconds": 88.0}
    second = precompile_record({"seconds": 26.5, "ok": True}, first)
    third = precompile_record({"seconds": 30.5, "ok": False}, second)
    assert third["seconds"] == 30.5 and third["ok"] is False and third["total_seconds"] == pytest.approx(145.0)
    # A record written before the sum was kept counts as its one call's seconds.
    assert precompile_record({"seconds": 10.0, "ok": True}, {"seconds": 66.0})["total_seconds"] == pytest.approx(76.0)
    # The report reads the sum, and an older record's seconds where it has none.
    assert mujoco_appendix.precompile_seconds({"precompile": third}) == pytest.approx(145.0)
    assert mujoco_appendix.precompile_seconds({"precompile": {"seconds": 66.0}}) == 66.0
    assert mujoco_appendix.precompile_seconds({}) is None
    line = mujoco_appendix.compile_share_line({"a": {"run_seconds": 100.0, "precompile": third}})
    assert "145 s in compile processes" in line


def test_the_compile_share_sums_compiles_in_runs_and_in_processes_against_run_seconds():
    programs = {
        "a": {"total": {"compile_seconds": 10.0, "run_seconds": 300.0}, "precompile": {"seconds": 90.0}},
        "b": {"compile_seconds": 50.0, "run_seconds": 50.0},  # a program of one call: no "total"
    }
    line = mujoco_appendix.compile_share_line(programs)
    assert "150 s compiling (60 s in the runs, 90 s in compile processes" in line
    assert "against 350 s running, a compile share of 30%" in line
