"""`ppo-jax experiment reward-landscapes`: its statistics against closed forms and scipy, its plan, and
(slow) the quick run's files, with the landscape's values against direct, un-vmapped `env.step` calls.

The quick run (reacher, a 13-point grid, two initial states) compiles one MJX program; the direct
steps compile one more (reset and one step, unbatched).
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy.signal import find_peaks

from experiments import reward_landscapes as rl
from ppo_jax.cli import experiment as cli_experiment
from ppo_jax.core.config import ConfigError
from ppo_jax.study.experiment import Options

# ---- statistics ---------------------------------------------------------------------------------


def scipy_peaks(values: np.ndarray, tolerance: float) -> int:
    """The 1-D reference: scipy's peaks of prominence >= tolerance, with the ends made peaks where
    they are maxima (scipy's find_peaks never returns an end point)."""
    pad = values.min() - 1e6
    return len(find_peaks(np.concatenate([[pad], values, [pad]]), prominence=tolerance)[0])


@pytest.mark.parametrize("seed", range(6))
def test_peaks_in_1d_are_scipys_prominent_peaks(seed):
    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.normal(size=80))  # a random walk: peaks of every prominence, ends included
    for tolerance in (0.0, 0.3, 1.0, 3.0):
        assert rl.count_peaks(values, tolerance) == scipy_peaks(values, tolerance)


def test_peaks_on_a_2d_grid_edges_and_plateaus():
    x = np.linspace(0, 4 * np.pi, 33)  # a step of pi/8: every maximum lies on the grid
    egg_box = np.cos(x)[:, None] * np.cos(x)[None, :]
    # Maxima (value 1) where both cosines are 1 (x, y in {0, 2pi, 4pi}: 9, edges and corners
    # included) or both -1 (x, y in {pi, 3pi}: 4); every saddle between them is at 0.
    assert rl.count_peaks(egg_box, 0.5) == 13
    assert rl.count_peaks(egg_box, 1.5) == 1  # none prominent enough; the highest counts
    g = np.linspace(-3, 3, 41)
    bump = lambda cx, cy: np.exp(-((g[:, None] - cx) ** 2 + (g[None, :] - cy) ** 2) / 0.5)  # noqa: E731
    two = bump(-1.5, 0.0) + 0.5 * bump(1.5, 0.0)  # the lower one's prominence: about 0.5
    assert rl.count_peaks(two, 0.4) == 2 and rl.count_peaks(two, 0.6) == 1
    disk = (g[:, None] ** 2 + g[None, :] ** 2 < 1.0).astype(float)  # a plateau is one peak
    assert rl.count_peaks(disk, 0.01) == 1
    assert rl.count_peaks(np.ones((5, 5)), 0.0) == 1


def test_roughness_of_a_parabola_and_of_a_jump():
    t = np.linspace(-1, 1, 41)
    h = t[1] - t[0]
    assert rl.roughness(3.0 * t**2) == pytest.approx(2 * 3.0 * h**2, rel=1e-9)  # |f''| h^2
    assert rl.roughness(np.where(t > 0.3, 2.0, 0.0)) == pytest.approx(2.0)
    grid = t[:, None] ** 2 + 5 * t[None, :] ** 2  # the larger curvature along the second axis
    assert rl.roughness(grid) == pytest.approx(2 * 5 * h**2, rel=1e-9)


def test_the_bandit_is_a_narrow_plateau_and_the_statistics_tell_smooth_from_not():
    offset = rl.offsets(rl.GRID)
    keep = rl.inside(offset)
    assert keep.sum() == 41 and offset[keep][[0, -1]].tolist() == [-1.0, 1.0]
    a = -1.5 + 1.5 * offset  # the bandit's box [-1.5, 1.5]
    bandit = rl.state_statistics(np.where((a > -1.0) & (a < -0.8), 1.0, 0.0)[None], None, offset)
    # 41 points 0.075 apart inside the bounds: -0.975, -0.9, -0.825 lie on the plateau.
    assert bandit["roughness"] == pytest.approx(1.0) and not bandit["smooth"]
    assert bandit["peaks_1d"] == 1 and bandit["support_share"] == pytest.approx(3 / 41)
    bowl = 1.0 - (offset[:, None] - 0.3) ** 2 - 0.5 * offset[None, :] ** 2  # one peak at (0.3, 0)
    stats = rl.state_statistics(np.stack([bowl[:, 30], bowl[30, :]]), bowl, offset)
    assert stats["smooth"] and stats["single_peak"] and stats["peaks_2d"] == 1 and not stats["flat"]
    assert stats["roughness"] == pytest.approx(2 * 0.05**2 / stats["reward_range"], rel=1e-3)  # float32 grid
    wavy = bowl + 0.1 * np.cos(12 * offset)[:, None]  # smooth, with peaks along the first axis
    stats = rl.state_statistics(np.stack([wavy[:, 30], wavy[30, :]]), wavy, offset)
    assert not stats["single_peak"] and stats["peaks_1d"] > 1 and stats["peaks_2d"] > 1
    flat = rl.state_statistics(np.ones((1, rl.GRID)), None, offset)  # inverted pendulum: 1 for any action
    assert flat["flat"] and flat["roughness"] == 0 and flat["peaks_1d"] == 1 and flat["support_share"] == 0


def test_actions_span_the_box_and_the_widest_dimensions_come_first():
    centre, half = np.array([0.0, 1.0, -2.0], np.float32), np.array([1.0, 0.5, 2.0], np.float32)
    offset = rl.offsets(5)  # -1.5, -0.75, 0, 0.75, 1.5
    slices = rl.slice_actions(centre, half, offset)
    np.testing.assert_allclose(slices[1, :, 1], [0.25, 0.625, 1.0, 1.375, 1.75])
    np.testing.assert_allclose(slices[1, :, [0, 2]], np.tile([[0.0], [-2.0]], (1, 5)))
    grid = rl.grid_actions(centre, half, offset, (2, 0))
    np.testing.assert_allclose(grid[4, 1], [-0.75, 1.0, 1.0])  # a[2] = -2 + 1.5 * 2, a[0] = -0.75
    spread = np.array([1.0, 3.0, 2.0])[:, None] * offset**2  # ranges inside the bounds: 0.56, 1.69, 1.13
    assert rl.rank_dimensions(np.stack([spread, spread]), offset).tolist() == [1, 2, 0]


# ---- the plan and bad input (nothing compiled) -------------------------------------------------


def test_plan_the_eight_tasks_and_the_bandit_and_quick_reacher():
    sweep = rl.plan(Options())
    assert [c.name for c in sweep.configurations] == [*rl.PAPER_TASKS, "single-peak"]
    assert all(c.seeds == tuple(range(5)) and c.labels["grid"] == 61 for c in sweep.configurations[:-1])
    quick = rl.plan(Options(quick=True, seeds=3))
    assert [(c.name, len(c.seeds), c.labels["grid"]) for c in quick.configurations] == [
        ("reacher", 3, 13),
        ("single-peak", 1, 61),
    ]
    capped = rl.plan(Options(tasks=("hopper",), env_sets={"ls_iterations": "8"}))
    assert capped.configurations[0].env_params["ls_iterations"] == 8
    with pytest.raises(ConfigError, match="not an MJX task"):
        rl.plan(Options(tasks=("single-peak",)))


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "lr=0.1"], "--set lr=... does not apply to reward-landscapes"),
        (["--tasks", "pong"], "--tasks 'pong' is not an MJX task"),
        (["--set", "env.episode_length=0"], "walker2d: episode_length=0 is invalid"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, words, capsys):
    assert cli_experiment.main(["reward-landscapes", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "allowed" in err


# ---- the quick run (slow: one MJX program, and the direct steps one more) ---------------------


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reward-landscapes")
    assert cli_experiment.main(["reward-landscapes", "--quick", "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_the_quick_run_writes_its_numbers_report_and_figures(quick):
    rows = list(csv.DictReader((quick / "results.csv").open()))
    assert [(r["configuration"], r["seed"]) for r in rows] == [("reacher", "0"), ("reacher", "1"), ("single-peak", "0")]
    reacher = rows[0]
    assert reacher["action_dims"] == "2" and reacher["smooth"] == "1" and reacher["single_peak"] == "1"
    # reacher's reward is -|a|^2 - (the fingertip's distance to the target), the first term filling
    # nearly all of its range (about 2) over the box [-1, 1]^2; its second difference on a 9-point
    # grid is 2 h^2 = 0.125 (h = 0.25), so its roughness is about 0.0625.
    assert float(reacher["reward_range"]) == pytest.approx(2.0, abs=0.02)
    assert float(reacher["roughness"]) == pytest.approx(0.0625, rel=0.02)
    assert rows[2]["smooth"] == "0" and float(rows[2]["roughness"]) == pytest.approx(1.0)
    summary = json.loads((quick / "summary.json").read_text())
    assert summary["configurations"][0]["compile_seconds"] > 0 and summary["configurations"][0]["steps"] == 2 * 195
    metrics = np.load(quick / "metrics" / "reacher.npz")
    assert metrics["reward_1d"].shape == (2, 2, 13) and metrics["reward_2d"].shape == (2, 13, 13)
    report = (quick / "report.md").read_text()
    assert "| inside the bounds, one step's reward is smooth (every initial state) |" in report
    assert "| 1 of 1 tasks; roughest: reacher 0.06" in report and "| reacher | 2 | 2 | a[" in report
    for name in ("reward_landscapes", "reward_landscapes_1d"):
        assert (quick / f"{name}.png").stat().st_size > 10_000 and (quick / f"{name}.svg").exists()


@pytest.mark.slow
def test_the_landscape_is_what_direct_env_steps_give(quick):
    import jax

    import envs

    env = envs.make("reacher")
    reward = jax.jit(lambda key, action: env.step(env.reset(key), action).reward)  # no vmap, no chunks
    m = np.load(quick / "metrics" / "reacher.npz")
    low, high = np.asarray(env.action_space.low), np.asarray(env.action_space.high)
    along = lambda k, dim: (low[dim] + high[dim]) / 2 + (k / 12 * 3.0 - 1.5) * (high[dim] - low[dim]) / 2  # noqa: E731
    i, j = (int(x) for x in m["dims_ranked"][0][:2])
    checks = []
    for state, dim, k in [(0, 0, 0), (0, 1, 4), (1, 0, 12), (1, 1, 7)]:  # beyond and inside the bounds
        action = np.zeros(2, np.float32)
        action[dim] = along(k, dim)
        checks.append((state, action, m["reward_1d"][state, dim, k]))
    for state, k, n in [(0, 2, 9), (1, 12, 0), (1, 6, 6)]:
        action = np.zeros(2, np.float32)
        action[i], action[j] = along(k, i), along(n, j)
        checks.append((state, action, m["reward_2d"][state, k, n]))
    direct = [float(reward(jax.random.key(state), action)) for state, action, _ in checks]
    np.testing.assert_allclose([c[2] for c in checks], direct, rtol=1e-5, atol=1e-6)
    assert len({round(d, 4) for d in direct}) == len(direct)  # the checks are of different rewards


@pytest.mark.slow
def test_replot_redraws_the_figures_from_the_folder(quick, capsys):
    (quick / "reward_landscapes.png").unlink()
    assert cli_experiment.main(["--replot", str(quick)]) == 0
    assert (quick / "reward_landscapes.png").exists()
    assert "the single-peak bandit's landscape" in capsys.readouterr().out
