"""score-weighting: one iteration's per-sample gradient weights, Gaussian vs a Beta of about the same shape (Fig. 8).

Set-up: single-peak with bounds [-3, 0] (wide, so that the bounds do not matter); a Gaussian
N(-0.9, 0.1^2), concentrated on the peak as in failure mode 1 just before it drifts off, and the
Beta on [-3, 0] with the same mean and standard deviation. One batch of 512 samples per seed;
advantage = reward - batch mean, normalised (the bandit set-up). At the start of the update
(pi_theta = pi_old, where every objective's gradient is the plain policy gradient):
- weight(a) = |grad_theta log pi_theta(a)|, over the parameters the trainer learns
  (loc, log_scale; alpha_raw, beta_raw): how strongly one sample can move the policy;
- contribution_i = <g_i, g> / |g|^2 with g_i = A_i grad log pi(a_i) / B and g = sum_i g_i: sample
  i's share of the update along its direction (they sum to 1).
Measured per seed: the share of sum_i |contribution_i| carried by the 5% of samples with the
largest |contribution|, and the share carried by the tail samples (|a - mean| > 2 std).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from experiments.bandit_plots import POLICY_COLORS, pyplot, save
from ppo_jax.io.stats import bootstrap_ci
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.report import Claim, fmt_ci
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult

NAME = "score-weighting"
KIND = "bandit"
DESCRIPTION = (
    "Why Gaussian policies fail in mode 1: the Gaussian score function weights samples in the tails "
    "heavily (growing like (a - mu)^2 / sigma^2), so a few tail samples dominate an update; a Beta of "
    "the same shape weights its samples more evenly."
)
BOUNDS = (-3.0, 0.0)
MEAN, STD = -0.9, 0.1
BATCH = 512
TOP_SHARE = 0.05


def beta_matching(mean: float, std: float, low: float, high: float) -> tuple[float, float]:
    """Beta(alpha, beta) on [low, high] with the given mean and standard deviation (moments)."""
    m, v = (mean - low) / (high - low), (std / (high - low)) ** 2
    common = m * (1 - m) / v - 1
    return m * common, (1 - m) * common


def policy_params(policy: str) -> dict[str, np.ndarray]:
    """The distribution parameters (the trainer's own: what its tabular policy learns)."""
    if policy == "gaussian":
        return {"loc": np.array([MEAN], np.float32), "log_scale": np.array([np.log(STD)], np.float32)}
    alpha, beta = beta_matching(MEAN, STD, *BOUNDS)
    inverse_softplus = lambda y: y + np.log(-np.expm1(-y))  # noqa: E731  the x with softplus(x) = y
    return {
        "alpha_raw": np.array([inverse_softplus(alpha - 1.0)], np.float32),
        "beta_raw": np.array([inverse_softplus(beta - 1.0)], np.float32),
    }


def plan(options: Options) -> Sweep:
    seeds = seeds_of(options, default=20, quick=5)
    configurations = []
    for policy in ("gaussian", "beta"):
        # The Gaussian's parameters below are loc and log_scale of an unsquashed N(MEAN, STD^2):
        # tanh_squash and gaussian_scale are held at their defaults like the swept keys.
        config, env_params = configure(
            "single-peak",
            options,
            ("policy", "env.low", "env.high", "batch_size", "tanh_squash", "gaussian_scale"),
            {"policy": policy, "batch_size": BATCH},
            {"low": BOUNDS[0], "high": BOUNDS[1]},
        )
        configurations.append(Configuration(policy, {"policy": policy}, "single-peak", env_params, config, seeds))
    return Sweep(NAME, tuple(configurations))


def one_iteration(configuration: Configuration):
    """`batch(key) -> per-sample arrays` and `curve(grid) -> (density, weight)` for one policy, jit-able."""
    # deferred: JAX takes seconds to import, and planning this experiment and redrawing its report need none
    import jax
    import jax.numpy as jnp

    from ppo_jax.core.advantages import normalize
    from ppo_jax.core.distributions import make_family

    env = configuration.make_env()
    family = make_family(configuration.config, env.action_space)
    params = {k: jnp.asarray(v) for k, v in policy_params(configuration.labels["policy"]).items()}
    score = jax.vmap(jax.grad(lambda p, a: family.log_prob(p, a)), in_axes=(None, 0))
    flat = lambda tree: jnp.concatenate([x.reshape(x.shape[0], -1) for x in jax.tree_util.tree_leaves(tree)], axis=1)  # noqa: E731

    def batch(key):
        sample_key, noise_key = jax.random.split(key)
        actions = jax.vmap(lambda k: family.sample(params, k))(jax.random.split(sample_key, BATCH))
        rewards = env.mean_reward(family.env_action(actions)) + env.noise * jax.random.normal(noise_key, (BATCH,))
        advantages = normalize(rewards - jnp.mean(rewards))
        grads = flat(score(params, actions))  # [B, P]
        per_sample = advantages[:, None] * grads / BATCH
        total = jnp.sum(per_sample, axis=0)
        return {
            "action": actions[:, 0],
            "reward": rewards,
            "advantage": advantages,
            "weight": jnp.linalg.norm(grads, axis=1),
            "contribution": per_sample @ total / jnp.sum(total**2),
        }

    def curve(grid):
        a = grid[:, None]
        return jnp.exp(jax.vmap(lambda x: family.log_prob(params, x))(a)), jnp.linalg.norm(
            flat(score(params, a)), axis=1
        )

    return jax.jit(jax.vmap(batch)), jax.jit(curve)


def run(sweep: Sweep, log=print) -> SweepResult:
    # deferred: JAX takes seconds to import, and planning this experiment and redrawing its report need none
    import jax

    from ppo_jax.run.runtime import device_description
    from ppo_jax.run.starts import seed_keys

    start = time.perf_counter()
    metrics, timing = {}, {}
    grid = np.linspace(BOUNDS[0], BOUNDS[1], 601, dtype=np.float32)
    for c in sweep.configurations:
        t0 = time.perf_counter()
        batch, curve = one_iteration(c)
        out = {k: np.asarray(v) for k, v in jax.device_get(batch(seed_keys(c.seeds))).items()}
        density, weight = (np.asarray(x) for x in curve(grid))
        S = len(c.seeds)
        out.update(
            grid=np.tile(grid, (S, 1)), grid_density=np.tile(density, (S, 1)), grid_weight=np.tile(weight, (S, 1))
        )
        metrics[c.name] = out
        timing[c.name] = {"seconds": time.perf_counter() - t0}
        log(f"  {c.name}: {S} batches of {BATCH} in {timing[c.name]['seconds']:.1f} s")
    return SweepResult(sweep, metrics, timing, "", time.perf_counter() - start, device_description())


def seed_values(result: SweepResult, configuration: Configuration) -> dict[str, np.ndarray]:
    m = result.metrics[configuration.name]
    share = np.abs(m["contribution"])
    k = max(1, int(round(TOP_SHARE * share.shape[1])))
    top = np.sort(share, axis=1)[:, -k:].sum(axis=1) / share.sum(axis=1)
    tail = np.abs(m["action"] - MEAN) > 2 * STD
    return {"top5_contribution_share": top, "tail_contribution_share": (share * tail).sum(axis=1) / share.sum(axis=1)}


def claims(result: SweepResult) -> list[Claim]:
    g = seed_values(result, result.configuration("gaussian"))
    b = seed_values(result, result.configuration("beta"))
    tg, tb = bootstrap_ci(g["top5_contribution_share"]), bootstrap_ci(b["top5_contribution_share"])
    wg, wb = bootstrap_ci(g["tail_contribution_share"]), bootstrap_ci(b["tail_contribution_share"])
    return [
        Claim(
            "share of the update from the top 5% of samples: Gaussian vs Beta",
            "Gaussian: a few tail samples dominate; Beta: even",
            f"Gaussian {fmt_ci(tg[0], tg[1:])} vs Beta {fmt_ci(tb[0], tb[1:])}",
            tg[1] > tb[2],
            "Gaussian's CI above Beta's",
        ),
        Claim(
            "share of the update from tail samples (|a - mean| > 2 std): Gaussian vs Beta",
            "Gaussian's tail samples dominate",
            f"Gaussian {fmt_ci(wg[0], wg[1:])} vs Beta {fmt_ci(wb[0], wb[1:])}",
            wg[1] > wb[2],
            "Gaussian's CI above Beta's",
            "A Beta matched in mean and std to a narrow Gaussian has large alpha and beta (about 130 and 56 "
            "here) and is itself close to a Gaussian, so the two weightings differ less than in the paper's "
            "figure, whose exact policies are not stated; the difference grows as the policy widens.",
        ),
    ]


def figures(result: SweepResult, out: Path) -> list[Path]:
    plt = pyplot()
    fig, axes = plt.subplots(2, 4, figsize=(17, 7))
    for row, policy in enumerate(("gaussian", "beta")):
        m = result.metrics[policy]
        color = POLICY_COLORS[policy]
        a, r = m["action"][0], m["reward"][0]
        axes[row][0].scatter(a, r, s=6, alpha=0.5, color=color, lw=0)
        axes[row][0].set(xlabel="sampled action a", ylabel="reward", title=f"{policy}: samples and rewards (seed 0)")
        axes[row][1].plot(m["grid"][0], m["grid_density"][0], color=color)
        axes[row][1].set(xlabel="action a", ylabel="policy density", title="policy distribution")
        axes[row][2].plot(m["grid"][0], m["grid_weight"][0], color="black", lw=1, label="|grad log pi(a)|")
        axes[row][2].scatter(a, m["weight"][0], s=6, alpha=0.5, color=color, lw=0, label="the samples")
        axes[row][2].set(
            xlabel="action a", ylabel="|grad_theta log pi(a)|", yscale="log", title="per-sample weight in the gradient"
        )
        axes[row][2].legend(frameon=False, fontsize=8)
        axes[row][3].scatter(a, m["contribution"][0], s=6, alpha=0.6, color=color, lw=0)
        axes[row][3].axhline(0, color="black", lw=0.6)
        share = seed_values(result, result.configuration(policy))["top5_contribution_share"][0]
        axes[row][3].set(
            xlabel="sampled action a",
            ylabel="share of the update",
            title=f"per-sample contribution (top 5%: {share:.0%} of it)",
        )
    fig.suptitle(
        f"One PPO iteration on single-peak with bounds {list(BOUNDS)}: Gaussian N({MEAN}, {STD}^2) vs the "
        "Beta with the same mean and std",
        fontsize=10,
    )
    return [save(fig, Path(out) / "score_weighting.png")]
