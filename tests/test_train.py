"""The PPO loop: shapes, determinism, vmap/single and chunk equivalence, Hyperparams vmapping, learning.

Compiles dominate the run time on the CPU, so every program is compiled once (module-scoped
fixtures) with the runner's CPU compiler options, and the small programs share one config. Where a
test does not need vmap, seeds run one after another through one compiled single-seed program:
on the CPU a vmapped program takes about twice as long to compile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import ppo_jax
from ppo_jax.run.runtime import compiler_options
from ppo_jax.run.starts import seed_keys

OPTIONS = compiler_options()
ITERATIONS = 6
# 256 samples per iteration, not 32: with 32 samples of 10 arms some arms go unsampled, their
# gradient is then pure rounding noise (-p_j * mean(normalised A) ~ 1e-9), and Adam (eps 1e-8)
# turns that noise into lr-sized steps. Two programs that merely round differently (e.g. lr as a
# vmapped input vs a constant) then differ by ~1e-3 in the logits after 6 iterations; with 256
# samples every arm is sampled and they agree to ~1e-7.
BATCH = 256


def compile_(fn, *args):
    """`jax.jit(fn)` compiled ahead of time for `args` (XLA's faster CPU options, as the runner uses)."""
    return jax.jit(fn).lower(*args).compile(OPTIONS)


def stack(items):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *items)


def take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def assert_trees_close(a, b, rtol=1e-5, atol=1e-6):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def bit_identical(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_seed_keys_takes_a_sequence_of_seeds_and_refuses_a_bare_int_in_one_line():
    keys = seed_keys(range(3))
    assert keys.shape == (3,)
    # Seed k is jax.random.key(k), whatever the sequence's type.
    for seeds in (range(3), [0, 1, 2], np.arange(3), jnp.arange(3), (np.uint32(0), np.int64(1), 2)):
        assert np.array_equal(jax.random.key_data(seed_keys(seeds)), jax.random.key_data(keys))
    with pytest.raises(ppo_jax.ConfigError) as info:
        seed_keys(10)
    assert str(info.value) == (
        "seeds=10 is one integer; allowed: a sequence of seeds, e.g. range(10) for seeds 0 .. 9 "
        "or [10] for seed 10 alone"
    )
    for bad in ([], [-1], [2**32], [1.5], [True], None, "ab"):
        with pytest.raises(ppo_jax.ConfigError, match=r"; allowed: a sequence of one or more integers in \[0, 2\^32"):
            seed_keys(bad)


@pytest.mark.parametrize(
    "seeds, words",
    [
        ([1.5, 2], ["seeds=[1.5, 2]", "1.5 is not an integer"]),
        (np.array([0.0, 1.0]), ["0.0 is not an integer"]),
        ([0, 0], ["seeds=[0, 0] repeats seed 0", "distinct integers"]),
        ([3, 1, 3], ["repeats seed 3"]),
    ],
)
def test_every_entry_that_takes_seeds_refuses_a_float_and_a_repeat_in_one_line_before_building(
    seeds, words, monkeypatch
):
    """run_seeds, run_packed and grid_runs refuse a seed that is not an integer (int() would
    truncate 1.5 to 1) and a seed given twice (the same run twice, counted twice in every mean),
    with one line naming it, before anything is built; seed_keys, which gives a key per run,
    refuses the float and keeps a repeat (a grid's points share their seeds)."""
    import ppo_jax.run.runner as runner

    def refuse(*args, **kwargs):
        raise AssertionError("a trainer was built for bad seeds")

    monkeypatch.setattr(runner, "make_trainer", refuse)
    env = envs.make("discrete-bandit", num_actions=10)
    config = envs.get_spec("discrete-bandit").default_config()
    grid = ppo_jax.Hyperparams.grid(config, lr=[0.1, 0.03])
    for entry in (
        lambda: ppo_jax.run_seeds(config, env, seeds),
        lambda: ppo_jax.run_packed([config, config.replace(objective="kl-forward")], env, [[0], seeds]),
        lambda: ppo_jax.grid_runs(grid, seeds),
    ):
        with pytest.raises(ppo_jax.ConfigError) as info:
            entry()
        message = str(info.value)
        assert "\n" not in message and "allowed: a sequence of one or more" in message
        for word in words:
            assert word in message, (word, message)
    repeated = not any(isinstance(s, float) for s in np.asarray(seeds).tolist())
    if repeated:
        keys = jax.random.key_data(seed_keys(seeds))
        assert np.array_equal(keys, jax.random.key_data(jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))))
    else:
        with pytest.raises(ppo_jax.ConfigError, match="is not an integer"):
            seed_keys(seeds)


# ---- the small set-up: discrete bandit, 10 arms, 6 iterations, batch 256, 1 minibatch, 2 epochs ----


@pytest.fixture(scope="module")
def small():
    env = envs.make("discrete-bandit", num_actions=10)
    config = (
        envs.get_spec("discrete-bandit").default_config().replace(iterations=ITERATIONS, epochs=2, batch_size=BATCH)
    )
    assert (config.minibatches, config.lr) == (1, 0.1)
    trainer = ppo_jax.make_trainer(config, env)
    return env, config, trainer


@pytest.fixture(scope="module")
def vmapped(small):
    _, _, trainer = small
    keys = seed_keys([0, 1, 2])
    state, metrics = compile_(jax.vmap(trainer.train), keys)(keys)
    return jax.device_get(state), jax.device_get(metrics)


@pytest.fixture(scope="module")
def single_train(small):
    _, _, trainer = small
    return compile_(trainer.train, seed_keys([0])[0])


def test_metrics_shapes_and_finite(vmapped):
    state, metrics = vmapped
    for name in (
        "episode_return",
        "reward",
        "loss",
        "policy_loss",
        "entropy",
        "kl_old_new",
        "kl_new_old",
        "clip_fraction",
        "grad_norm",
        "p_optimal",
        "p_half",
        "episodes",
        "lr",
    ):
        assert name in metrics, name
    for name, value in metrics.items():
        value = np.asarray(value)
        assert value.shape[:2] == (3, ITERATIONS), (name, value.shape)
        assert np.all(np.isfinite(value)), name
    assert np.all(metrics["episodes"] == BATCH)  # one-step episodes: every sample ends one
    np.testing.assert_array_equal(np.asarray(state.iteration), [ITERATIONS] * 3)
    np.testing.assert_allclose(metrics["lr"], 0.1, rtol=1e-6)
    assert np.all((metrics["p_optimal"] >= 0) & (metrics["p_optimal"] <= 1))
    # The policy moved: the last iteration's entropy is below the uniform policy's log(10).
    assert np.all(metrics["entropy"][:, -1] < np.log(10) - 1e-3)
    assert np.asarray(state.params["policy"]["params"]["logits"]).shape == (3, 10)
    assert metrics["advantage_hist"].shape == (3, ITERATIONS, 42)
    np.testing.assert_array_equal(metrics["advantage_hist"].sum(axis=-1), BATCH)  # every sample, once


def test_the_advantage_histogram_counts_the_batchs_normalised_advantages_as_numpy_does(small, vmapped):
    # Each seed's first batch rebuilt from the trainer's pieces and keys (as Trainer._iteration
    # splits them), its z-scores counted by numpy.histogram over the metric's edges.
    from ppo_jax.core.advantage_histogram import EDGES
    from ppo_jax.core.advantages import normalize

    _, _, trainer = small
    _, metrics = vmapped

    def first_z_scores(key):
        state = trainer.init(key)
        _, unroll_key, _ = jax.random.split(state.key, 3)
        _, _, transitions = trainer.rollout(state, unroll_key)
        batch, _ = trainer.advantages.batch(None, transitions)
        return normalize(batch["advantages"])

    keys = seed_keys([0, 1, 2])
    for k, z in enumerate(np.asarray(compile_(jax.vmap(first_z_scores), keys)(keys))):
        expected, _ = np.histogram(z, EDGES)
        np.testing.assert_array_equal(metrics["advantage_hist"][k, 0], expected)
        assert np.count_nonzero(expected) >= 3
    assert not np.array_equal(metrics["advantage_hist"][:, 1], metrics["advantage_hist"][:, 0])


@pytest.mark.slow
def test_recording_the_advantage_histogram_changes_no_other_metric_bit_for_bit(small, vmapped):
    env, config, _ = small
    trainer = ppo_jax.make_trainer(config.replace(advantage_histogram=False), env)
    keys = seed_keys([0, 1, 2])
    _, off = jax.device_get(compile_(jax.vmap(trainer.train), keys)(keys))
    _, on = vmapped
    assert set(on) - set(off) == {"advantage_hist"}
    for name, value in off.items():
        np.testing.assert_array_equal(on[name], value, err_msg=name)


def test_vmapped_seed_equals_single_run(vmapped, single_train):
    v_state, v_metrics = vmapped
    for k in (0, 2):
        state, metrics = jax.device_get(single_train(seed_keys([k])[0]))
        assert_trees_close(metrics, take(v_metrics, k))
        assert_trees_close(state.params, take(v_state.params, k))
    # Observed on the CPU (jax 0.10, XLA backend optimisation level 1): NOT bit-identical; the
    # metrics and final params agree to float32 rounding (logits within 2.4e-7, entropy within
    # 1.4e-6 of 2.30, KLs within 2.6e-7 of ~0.02, hence atol 1e-6 beside rtol 1e-5). Over a long
    # run such differences can grow: on single-peak (100 iterations, 8 seeds) seed 0 ends at
    # return 1.002 vmapped and 0.953 alone, and seeds can flip between on and off the peak.


def test_a_runs_sums_do_not_depend_on_how_many_runs_share_its_program():
    """With the runner's CPU options a vmapped reduction sums each run's values in the same order in
    a batch of 2 as in a batch of 600 (XLA's default hands reductions of 4096 elements or more to
    YNNPACK, which sums in another order: the quick start's 60 runs and failure-discrete's 600 then
    rounded apart from iteration 1)."""
    x = np.random.default_rng(0).normal(size=(600, 32)).astype(np.float32)
    row_sums = lambda batch: compile_(jax.vmap(jnp.sum), batch)(batch)  # noqa: E731
    np.testing.assert_array_equal(np.asarray(row_sums(x))[:2], np.asarray(row_sums(x[:2])))


@pytest.mark.slow
def test_the_api_compiled_as_run_seeds_compiles_is_run_seeds_bit_for_bit(small, vmapped):
    """`jax.jit(jax.vmap(make_train(config, env)))` compiled with compiler_options() and given the
    Hyperparams (rather than folding the config's floats in as constants) is the program run_seeds
    runs, bit for bit (docs/design.md, Determinism). The fixture's program folds them in: it trains
    alike here (the same rewards), though its loss metrics may round otherwise."""
    env, config, trainer = small
    keys = seed_keys([0, 1, 2])
    hparams = stack([ppo_jax.Hyperparams.from_config(config)] * 3)
    _, metrics = jax.device_get(compile_(jax.vmap(ppo_jax.make_train(config, env)), keys, hparams)(keys, hparams))
    result = ppo_jax.run_seeds(config, env, [0, 1, 2])
    assert sorted(metrics) == sorted(result.metrics)
    for name, values in metrics.items():
        np.testing.assert_array_equal(np.asarray(values), result.metrics[name], err_msg=name)
    _, folded = vmapped
    np.testing.assert_array_equal(folded["reward"], result.metrics["reward"])


def test_same_key_same_result_different_keys_differ(vmapped, single_train):
    key = seed_keys([1])[0]
    _, m1 = jax.device_get(single_train(key))
    _, m2 = jax.device_get(single_train(key))
    assert bit_identical(m1, m2)
    _, metrics = vmapped
    for a, b in ((0, 1), (0, 2), (1, 2)):
        assert not np.allclose(metrics["episode_return"][a], metrics["episode_return"][b])
        assert not np.allclose(metrics["p_optimal"][a], metrics["p_optimal"][b])


@pytest.mark.parametrize("name", ["contextual-bandit", "discrete-bandit"])
def test_init_params_are_the_parameters_init_starts_from(name):
    """`Trainer.init_params` (what tests/test_mjx.py compiles instead of a whole MJX init) gives
    `init(key).params` bit for bit: an MLP policy with its value net, and a tabular one."""
    env = envs.make(name)
    trainer = ppo_jax.make_trainer(envs.get_spec(name).default_config(), env)
    keys = seed_keys([0, 1])
    for key in keys:
        assert bit_identical(trainer.init_params(key), trainer.init(key).params)
    if name == "contextual-bandit":  # a tabular policy starts uniform whatever the key; an MLP does not
        assert not bit_identical(trainer.init_params(keys[0]), trainer.init_params(keys[1]))


@pytest.mark.slow
def test_chunk_invariance(small, single_train):
    _, _, trainer = small
    key = seed_keys([4])[0]
    state0 = compile_(trainer.init, key)(key)
    # Trainer.run(state0, 6) is exactly what the compiled train(key) runs (train = run(init(key), 6)),
    # so the 6-iteration side reuses that program instead of compiling run(., 6) once more.
    whole, m_whole = jax.device_get(single_train(key))
    run3 = compile_(lambda s: trainer.run(s, 3), state0)
    half, m_a = run3(state0)
    chained, m_b = jax.device_get(run3(half))
    m_chained = jax.tree_util.tree_map(lambda a, b: np.concatenate([a, b]), jax.device_get(m_a), m_b)
    assert m_whole["episode_return"].shape == (6,) and m_b["episode_return"].shape == (3,)
    assert_trees_close(m_chained, m_whole)
    assert_trees_close(chained.params, whole.params)
    assert_trees_close(chained.opt_state, whole.opt_state)
    assert int(chained.iteration) == 6 and int(jax.device_get(half).iteration) == 3
    # The second chunk continues the first: it is not a restart from state0.
    assert not np.allclose(m_b["p_optimal"], m_a["p_optimal"])


@pytest.mark.slow
def test_hyperparams_vmapped(small, single_train):
    env, config, trainer = small
    lrs = [0.01, 0.1]
    hp = stack([ppo_jax.Hyperparams.from_config(config, lr=lr) for lr in lrs])
    key = seed_keys([3])[0]
    keys = jnp.stack([key, key])
    state, metrics = jax.device_get(compile_(jax.vmap(trainer.train), keys, hp)(keys, hp))
    np.testing.assert_allclose(metrics["lr"], np.array(lrs)[:, None] * np.ones(ITERATIONS), rtol=1e-6)

    # lr = 0.1 is the small config's own lr; lr = 0.01 needs its own program.
    separate = {0.1: jax.device_get(single_train(key))}
    low = ppo_jax.make_trainer(config.replace(lr=0.01), env)
    separate[0.01] = jax.device_get(compile_(low.train, key)(key))
    for i, lr in enumerate(lrs):
        s, m = separate[lr]
        assert_trees_close(m, take(metrics, i))
        assert_trees_close(s.params, take(state.params, i))
    # The lr does change the run.
    assert not np.allclose(metrics["p_optimal"][0], metrics["p_optimal"][1], atol=1e-3)
    assert not np.allclose(
        state.params["policy"]["params"]["logits"][0], state.params["policy"]["params"]["logits"][1], atol=1e-3
    )


def readme_grid_example() -> str:
    """The README's Python block that builds a `Hyperparams.grid` and trains it."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", readme, re.S) if "Hyperparams.grid" in b]
    assert len(blocks) == 1, "the README has one Python example of Hyperparams.grid"
    return blocks[0]


@pytest.mark.slow
def test_readme_grid_example_runs_every_point_on_the_same_seeds_each_run_as_alone(small):
    """The README's grid trains in one vmapped program every grid point on the same seeds (so that
    points differ in their values, not their seeds' luck), each run as the same seed and values
    alone (iteration 1, to float32 rounding: PPO on a bandit amplifies rounding over iterations),
    and summarises each point over its seeds."""
    env, small_config, _ = small
    config = small_config.replace(objective="kl-reverse")  # the README's objective, which reads kl_beta
    namespace = {
        "jax": jax,
        "ppo_jax": ppo_jax,
        "envs": envs,
        "env": env,
        "config": config,
        "print": lambda *a, **k: None,
    }
    exec(readme_grid_example(), namespace)
    grid, runs, metrics = namespace["grid"], namespace["runs"], jax.device_get(namespace["metrics"])
    points, seeds = len(grid.lr), len(runs.seeds)
    assert points >= 2 and seeds >= 2 and metrics["lr"].shape[0] == points * seeds
    for p in range(points):
        rows = slice(p * seeds, (p + 1) * seeds)
        np.testing.assert_array_equal(jax.random.key_data(runs.keys[rows]), jax.random.key_data(seed_keys(runs.seeds)))
        for name in ("lr", "kl_beta"):
            np.testing.assert_array_equal(
                np.asarray(getattr(runs.hparams, name))[rows], np.asarray(getattr(grid, name))[p]
            )
    trainer = ppo_jax.make_trainer(config, env)
    alone = compile_(trainer.train, runs.keys[0], take(runs.hparams, 0))
    first = lambda tree: jax.tree_util.tree_map(lambda x: np.asarray(x)[0], tree)  # noqa: E731
    for r in (0, seeds - 1, seeds, points * seeds - 1):  # the first and last seed of two points
        _, m = jax.device_get(alone(runs.keys[r], take(runs.hparams, r)))
        assert_trees_close(first(m), first(take(metrics, r)), rtol=1e-5, atol=1e-6)
    # Points with other values are other runs: seed 0 of each point trains otherwise.
    assert len({float(x) for x in np.asarray(metrics["policy_loss"])[::seeds, 0]}) == points
    summary = runs.summary(metrics["p_optimal"][:, -1])
    assert [(s["lr"], s["kl_beta"]) for s in summary] == [(0.1, 1.0), (0.1, 3.0), (0.03, 1.0), (0.03, 3.0)]
    for p, s in enumerate(summary):
        values = metrics["p_optimal"][p * seeds : (p + 1) * seeds, -1]
        assert s["seeds"] == seeds and s["mean"] == pytest.approx(float(np.mean(values)))
        assert values.min() <= s["ci95"][0] <= s["mean"] <= s["ci95"][1] <= values.max()


def test_hyperparams_from_config_broadcasts_the_fields_not_swept_so_vmap_takes_them(small):
    _, config, trainer = small
    lrs = jnp.array([0.1, 0.03, 0.01, 0.003])
    grid = ppo_jax.Hyperparams.from_config(config, lr=lrs)
    np.testing.assert_array_equal(np.asarray(grid.lr), np.asarray(lrs))
    for name in ("clip_eps", "kl_beta", "entropy_coef"):
        np.testing.assert_array_equal(np.asarray(getattr(grid, name)), np.full(4, getattr(config, name), np.float32))
    shapes = jax.eval_shape(jax.vmap(trainer.train), seed_keys(range(4)), grid)  # traced, not compiled
    assert shapes[1]["lr"].shape == (4, ITERATIONS)
    # Nothing swept: scalars, as one run takes them.
    assert all(np.shape(x) == () for x in ppo_jax.Hyperparams.from_config(config, lr=0.5))


@pytest.mark.parametrize(
    "changes, names",
    [
        (dict(lr=[0.1, 0.2], clip_eps=[0.1, 0.2, 0.3]), ("clip_eps", "3 values", "2 values")),
        (dict(kl_beta=[[1.0, 2.0], [3.0, 4.0]]), ("kl_beta", "(2, 2)", "1-d")),
        (dict(lr=[]), ("lr", "0 values")),
        (dict(learning_rate=[0.1]), ("learning_rate", "lr, clip_eps, kl_beta, entropy_coef")),
    ],
)
def test_hyperparams_refuse_what_vmap_could_not_take_in_one_line(small, changes, names):
    from ppo_jax.core.config import ConfigError

    _, config, _ = small
    for build in ("from_config", "grid"):
        if build == "grid" and "clip_eps" in changes:
            continue  # a grid takes lists of any lengths
        with pytest.raises(ConfigError) as err:
            getattr(ppo_jax.Hyperparams, build)(config, **changes)
        message = str(err.value)
        assert "\n" not in message and "allowed" in message, message
        for name in names:
            assert name in message, (name, message)


@pytest.mark.parametrize(
    "objective, scaling, changes, names",
    [
        ("clip", "none", dict(kl_beta=[1.0, 3.0]), ("kl_beta", "objective='clip'", "lr, clip_eps, entropy_coef")),
        ("kl-reverse", "none", dict(clip_eps=[0.1, 0.2]), ("clip_eps", "objective='kl-reverse'", "clip_fraction")),
        ("none", "none", dict(lr=[0.1, 0.03], kl_beta=[1.0, 3.0]), ("kl_beta", "objective='none'")),
        ("kl-forward", "return-std", dict(reward_scale=[1.0, 10.0]), ("reward_scale", "reward_scaling='return-std'")),
    ],
)
def test_a_sweep_of_a_float_the_training_does_not_read_is_refused_in_one_line(
    small, objective, scaling, changes, names
):
    """Its runs would be one run, silently: kl_beta under the clipped objective, clip_eps under a KL
    penalty, reward_scale without constant reward scaling."""
    from ppo_jax.core.config import ConfigError

    config = small[1].replace(objective=objective, reward_scaling=scaling)
    for build in ("from_config", "grid"):
        with pytest.raises(ConfigError) as err:
            getattr(ppo_jax.Hyperparams, build)(config, **changes)
        message = str(err.value)
        assert "\n" not in message and "allowed" in message and "one run" in message, message
        for name in names:
            assert name in message, (name, message)


def test_a_sweep_of_the_floats_the_training_reads_is_taken(small):
    _, config, _ = small
    kl = config.replace(objective="kl-forward")
    np.testing.assert_array_equal(
        ppo_jax.Hyperparams.grid(kl, lr=[0.1, 0.03], kl_beta=[1.0, 3.0]).kl_beta, [1, 3, 1, 3]
    )
    # Held at one value (a list of one, or equal values) an unread float is no sweep.
    assert ppo_jax.Hyperparams.grid(config, lr=[0.1, 0.03], kl_beta=[2.0]).kl_beta.tolist() == [2.0, 2.0]
    assert ppo_jax.Hyperparams.from_config(config, lr=[0.1, 0.03], kl_beta=[2.0, 2.0]).kl_beta.tolist() == [2.0, 2.0]
    constant = config.replace(reward_scaling="constant")
    assert ppo_jax.Hyperparams.from_config(constant, reward_scale=[1.0, 10.0]).reward_scale.tolist() == [1.0, 10.0]


def test_hyperparams_grid_is_the_cartesian_product_in_field_order(small):
    import itertools

    _, config, _ = small
    lrs, clips = [1e-3, 3e-4, 1e-4], [0.1, 0.2]
    # Keyword order does not matter: rows run through lr (slowest), then clip_eps (fastest).
    grid = ppo_jax.Hyperparams.grid(config, clip_eps=clips, lr=lrs, entropy_coef=0.01)
    expected = np.array(list(itertools.product(lrs, clips)), np.float32)
    assert all(np.shape(x) == (6,) for x in grid)
    np.testing.assert_array_equal(np.asarray(grid.lr), expected[:, 0])
    np.testing.assert_array_equal(np.asarray(grid.clip_eps), expected[:, 1])
    np.testing.assert_array_equal(np.asarray(grid.kl_beta), np.full(6, config.kl_beta, np.float32))
    np.testing.assert_array_equal(np.asarray(grid.entropy_coef), np.full(6, 0.01, np.float32))
    kl = config.replace(objective="kl-forward")  # an objective that reads kl_beta
    three = ppo_jax.Hyperparams.grid(kl, lr=[1.0, 2.0], kl_beta=[3.0, 4.0, 5.0], entropy_coef=[0.0, 0.5])
    assert np.shape(three.lr) == (12,)
    np.testing.assert_array_equal(np.asarray(three.kl_beta)[:6], [3, 3, 4, 4, 5, 5])
    np.testing.assert_array_equal(np.asarray(three.entropy_coef)[:4], [0, 0.5, 0, 0.5])
    one = ppo_jax.Hyperparams.grid(config)
    assert all(np.shape(x) == (1,) for x in one) and float(one.lr[0]) == np.float32(config.lr)


# ---- learning (qualitative, with tolerance) -----------------------------------------------------


@pytest.mark.slow
def test_discrete_bandit_learns_with_paper_config():
    """kl-reverse at the paper's lr 0.1 finds the optimal arm of 10; lr 1e-5 stays near uniform."""
    env = envs.make("discrete-bandit", num_actions=10)
    config = envs.get_spec("discrete-bandit").default_config().replace(objective="kl-reverse")
    assert (config.iterations, config.epochs, config.lr) == (50, 10, 0.1)
    trainer = ppo_jax.make_trainer(config, env)
    seeds = 10
    # One program for both: the lr enters as Hyperparams (which carry the config's lr, see
    # test_hyperparams_vmapped), 0.1 (the paper's) or 1e-5, for seeds 0..9 each.
    keys = seed_keys(range(seeds))
    train = compile_(trainer.train, keys[0], ppo_jax.Hyperparams.from_config(config))
    runs = {}
    for lr in (0.1, 1e-5):
        hp = ppo_jax.Hyperparams.from_config(config, lr=lr)
        runs[lr] = [jax.device_get(train(keys[i], hp)[1]) for i in range(seeds)]
    final = lambda lr, name: np.array([m[name][-1] for m in runs[lr]])  # noqa: E731
    learned, frozen = final(0.1, "p_optimal"), final(1e-5, "p_optimal")
    # Observed: learned mean ~0.999 (every seed >= 0.95); frozen mean ~0.1005.
    assert learned.mean() > 0.8, learned
    assert abs(frozen.mean() - 0.1) < 0.02, frozen
    assert np.all(np.abs(frozen - 0.1) < 0.03), frozen
    assert final(0.1, "episode_return").mean() > 0.9
    assert final(1e-5, "episode_return").mean() < 0.6


@pytest.mark.slow
def test_mlp_policy_solves_contextual_bandit():
    env = envs.make("contextual-bandit")
    config = envs.get_spec("contextual-bandit").default_config().replace(iterations=40)
    assert (config.network, env.num_contexts, env.num_actions) == ("mlp", 4, 10)
    trainer = ppo_jax.make_trainer(config, env)
    keys = seed_keys([0, 1, 2])
    train = compile_(trainer.train, keys[0])
    runs = [jax.device_get(train(k)) for k in keys]
    metrics = {"episode_return": np.stack([m["episode_return"] for _, m in runs])}
    final = metrics["episode_return"][:, -5:].mean(axis=1)  # last 5 iterations (noise 0.1 per reward)
    best = np.stack([np.asarray(s.env_state.task["best"])[0] for s, _ in runs])  # [seeds, contexts]
    # A context-blind policy gets at most, over arms, the fraction of contexts that arm is best for.
    blind = np.array([np.bincount(b, minlength=env.num_actions).max() / env.num_contexts for b in best])
    # Observed: final ~1.0 for every seed (from ~0.1 at the start).
    assert np.all(final > 0.9), final
    assert np.all(final > blind + 0.2), (final, blind)
    assert np.all(metrics["episode_return"][:, 0] < 0.5)


@pytest.fixture(scope="module")
def single_peak_runs():
    env = envs.make("single-peak")
    base = envs.get_spec("single-peak").default_config()
    assert (base.iterations, base.batch_size, base.minibatches, base.epochs, base.lr) == (100, 512, 16, 10, 0.1)
    keys = seed_keys(range(8))
    out = {}
    for objective in ("clip", "kl-reverse"):
        trainer = ppo_jax.make_trainer(base.replace(objective=objective), env)
        train = compile_(trainer.train, keys[0])
        runs = [jax.device_get(train(k)[1]) for k in keys]
        out[objective] = {name: np.stack([m[name] for m in runs]) for name in ("episode_return",)}
    return out


@pytest.mark.slow
def test_single_peak_failure_mode_1(single_peak_runs):
    """The paper's failure mode 1 with its own set-up (100 iterations, 512 samples, 16 minibatches,
    10 epochs, lr 0.1), 8 seeds (0..7), single-seed programs at the runner's CPU options.

    Observed (CPU, jax 0.10): clip 0.000 (8/8 seeds off the peak), kl-reverse 0.869 (7/8 on the
    peak). Over 40 seeds: clip 0.014, kl-reverse 0.92 (37/40), kl-forward 0.52; the paper's
    reference code: 0.01, 0.995, 0.72 over 20 seeds. Which seeds fail is chaotic: the same seeds
    vmapped, or compiled at another XLA optimisation level, flip one or two seeds between on and
    off the peak (8-seed kl-reverse means seen: 0.625 to 0.875), so the test counts seeds on the
    peak (final return > 0.5) with a margin of two flips: clip at most 1 of 8, kl-reverse at least 5.
    """
    clip = single_peak_runs["clip"]["episode_return"]
    kl = single_peak_runs["kl-reverse"]["episode_return"]
    assert np.sum(clip[:, -1] > 0.5) <= 1, clip[:, -1]
    assert np.sum(kl[:, -1] > 0.5) >= 5, kl[:, -1]
    # clip does climb onto the peak before it drifts away.
    assert clip.max(axis=1).mean() > 0.3, clip.max(axis=1)


# ---- the Brax preset's Gaussian: tanh-squashed, std = softplus(head) + 1e-3 ------------------------


@pytest.mark.parametrize("task", ["ant", "hopper"])
def test_a_preset_is_that_preset_and_the_task_policy_with_nothing_of_the_other(task):
    """The MJX tasks' defaults are the paper preset; `--preset brax` once started from them, so the
    paper's value-net rate (value_lr=2e-5, 15x below Brax's 3e-4) ran in every Brax-preset run."""
    from ppo_jax.core.config import PRESETS, PPOConfig

    spec = envs.get_spec(task)
    for preset in ("brax", "paper"):
        assert spec.default_config(preset) == PPOConfig(policy="gaussian", **PRESETS[preset])
    assert spec.default_config("brax").value_lr is None and spec.default_config("paper").value_lr == 2e-5
    assert spec.default_config() == spec.default_config("paper")


@pytest.mark.slow
def test_brax_preset_policy_starts_near_std_0694_with_a_state_dependent_scale_head():
    from ppo_jax.core import distributions as D
    from ppo_jax.core.config import PRESETS, PPOConfig
    from ppo_jax.core.networks import make_networks
    from ppo_jax.core.spaces import Box

    # The orthogonal init's small policy head puts every start std at softplus(0) + 1e-3; the preset's
    # own lecun_uniform head spreads it around that value (0.36 to 1.05 on unit-variance inputs).
    config = PPOConfig(**PRESETS["brax"]).replace(kernel_init="orthogonal")
    assert (config.tanh_squash, config.gaussian_scale, config.state_dependent_std) == (True, "softplus", True)
    d, obs_size = 4, 6
    family = D.make_family(config, Box((-1.0,) * d, (1.0,) * d))
    nets = make_networks(config, family)
    params = nets.init(jax.random.PRNGKey(0), obs_size)["policy"]["params"]
    # Two heads of d outputs each on the last hidden layer (Brax's one head of 2d), no free std vector.
    hidden = config.hidden_sizes[-1]
    assert params["loc"]["kernel"].shape == (hidden, d) and params["scale_raw"]["kernel"].shape == (hidden, d)
    assert not any(k.startswith("log_scale") for k in params)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, obs_size))  # as after observation normalisation
    dist = nets.policy.apply({"params": params}, obs)
    std = np.asarray(family.stddev(dist))
    assert std.shape == (64, d)
    # softplus(0) + 1e-3 = 0.694, give or take what the gain-0.01 head adds.
    np.testing.assert_allclose(std, np.log(2.0) + 1e-3, atol=0.02)
    assert abs(std.mean() - (np.log(2.0) + 1e-3)) < 5e-3
    assert np.ptp(std, axis=0).min() > 0  # it varies with the observation
    # The default Gaussian keeps its state-independent log-std vector at exp(0) = 1.
    plain = PPOConfig()
    plain_family = D.make_family(plain, Box((-1.0,) * d, (1.0,) * d))
    plain_nets = make_networks(plain, plain_family)
    plain_params = plain_nets.init(jax.random.PRNGKey(0), obs_size)
    assert plain_params["policy"]["params"]["log_scale"].shape == (d,)
    np.testing.assert_allclose(
        np.asarray(plain_family.stddev(plain_nets.policy.apply(plain_params["policy"], obs))), 1.0
    )
    # ... and with state_dependent_std=False the softplus scale is such a vector too, at std 0.694.
    vector = config.replace(state_dependent_std=False)
    vector_params = make_networks(vector, family).init(jax.random.PRNGKey(0), obs_size)
    assert vector_params["policy"]["params"]["scale_raw"].shape == (d,)


@pytest.mark.slow
@pytest.mark.parametrize("network", ["mlp", "tabular"])
def test_brax_gaussian_trains_two_finite_iterations_on_a_bandit(network):
    from ppo_jax.core.config import PRESETS, PPOConfig

    env = envs.make("double-peak")
    spec = envs.get_spec("double-peak")
    config = PPOConfig(**dict(spec.ppo_defaults, **PRESETS["brax"])).replace(
        iterations=2, batch_size=80, num_envs=16, minibatches=4, eval_envs=0
    )  # one unroll of 5 per env
    if network == "tabular":  # exercises the tabular diagnostics (policy_std from the family's scale)
        config = config.replace(network="tabular", baseline="batch-mean", recompute_advantages=False)
    trainer = ppo_jax.make_trainer(config, env)
    state, metrics = jax.device_get(compile_(trainer.train, seed_keys([0])[0])(seed_keys([0])[0]))
    for name, value in metrics.items():
        assert np.all(np.isfinite(np.asarray(value, np.float64))), name
    assert np.asarray(metrics["episode_return"]).shape == (2,)
    # Four epochs of minibatches with advantages of their own (mlp) or the rollout's: each sample counted once.
    np.testing.assert_array_equal(np.asarray(metrics["advantage_hist"]).sum(axis=-1), config.batch_size)
    if network == "tabular":
        raw = np.asarray(metrics["policy/scale_raw"])[:, 0]
        np.testing.assert_allclose(np.asarray(metrics["policy_std"]), np.logaddexp(0.0, raw) + 1e-3, rtol=1e-5)


def test_unstamped_cache_entries_are_stamped_so_that_jax_can_write_again(tmp_path):
    # JAX's size-limited cache reads every entry's last-use stamp before a write: one entry
    # written without a limit (no stamp) makes every later write fail.
    lru_cache = pytest.importorskip("jax._src.lru_cache")
    from ppo_jax.run.runtime import stamp_unstamped_cache_entries

    (tmp_path / "old-cache").write_bytes(b"x" * 600)
    cache = lru_cache.LRUCache(str(tmp_path), max_size=1000)
    with pytest.raises(FileNotFoundError):
        cache.put("new", b"y" * 600)
    assert stamp_unstamped_cache_entries(tmp_path) == 1
    assert stamp_unstamped_cache_entries(tmp_path) == 0
    cache.put("new", b"y" * 600)
    # The stamp is the entry's mtime, so the old entry is the least recently used and goes first.
    assert cache.get("new") == b"y" * 600
    assert not (tmp_path / "old-cache").exists()


def test_unrolls_keep_each_envs_steps_in_order_so_their_gae_is_the_segmented_gae():
    from ppo_jax.core.advantage_modes import split_into_unrolls
    from ppo_jax.core.advantages import gae

    steps, n, length = 12, 3, 4
    rng = np.random.default_rng(1)
    rollout = [jnp.asarray(rng.normal(size=(steps, n)), jnp.float32) for _ in range(3)]
    terminated, truncated = jnp.asarray(rng.random((steps, n)) < 0.15), jnp.asarray(rng.random((steps, n)) < 0.1)
    whole, _ = gae(*rollout, terminated, truncated, 0.9, 0.8, segment=length)
    pieces = [split_into_unrolls(x, length) for x in (*rollout, terminated, truncated)]
    assert pieces[0].shape == (steps // length * n, length)
    np.testing.assert_array_equal(np.asarray(pieces[0][1]), np.asarray(rollout[0][:length, 1]))  # env 1, steps 0..3
    per_unroll, _ = gae(*(jnp.swapaxes(x, 0, 1) for x in pieces), 0.9, 0.8)
    np.testing.assert_allclose(
        np.asarray(jnp.swapaxes(per_unroll, 0, 1)), np.asarray(split_into_unrolls(whole, length)), rtol=1e-6, atol=1e-6
    )


@pytest.mark.slow
@pytest.mark.parametrize("minibatches", [1, 4])
def test_recomputed_advantages_match_the_rollouts_until_the_value_net_moves(minibatches):
    """One epoch of one minibatch: the value net in the loss is the rollout's, so recomputing the
    advantages there changes nothing; with four minibatches the later ones see a newer value net."""
    from ppo_jax.core.config import PPOConfig

    env = envs.make("double-peak")
    config = PPOConfig(**envs.get_spec("double-peak").ppo_defaults).replace(
        iterations=1,
        batch_size=64,
        num_envs=8,
        epochs=1,
        minibatches=minibatches,
        unroll_length=4,
        network="mlp",
        baseline="value",
    )
    key = seed_keys([0])[0]
    params, metrics = {}, {}
    for recompute in (False, True):
        trainer = ppo_jax.make_trainer(config.replace(recompute_advantages=recompute), env)
        state, metrics[recompute] = jax.device_get(compile_(trainer.train, key)(key))
        params[recompute] = jax.tree_util.tree_leaves(state.params)
    # Each minibatch's own counts, summed over the epoch: every sample once.
    np.testing.assert_array_equal(metrics[True]["advantage_hist"].sum(axis=-1), config.batch_size)
    gaps = [float(np.abs(a - b).max()) for a, b in zip(params[False], params[True])]
    # A recomputing run reports the minibatches' own advantages (before normalisation); with one
    # minibatch of the whole batch they are the rollout's.
    stats = {r: np.array([metrics[r]["advantage_mean"][0], metrics[r]["advantage_std"][0]]) for r in metrics}
    assert stats[False][1] > 0.1  # not normalised (that would be mean 0, std 1)
    if minibatches == 1:
        assert max(gaps) < 1e-5
        np.testing.assert_allclose(stats[True], stats[False], rtol=1e-5, atol=1e-6)
        # One minibatch of the whole batch: its own z-scores are the batch's, in the same bins.
        np.testing.assert_array_equal(metrics[True]["advantage_hist"], metrics[False]["advantage_hist"])
    else:
        assert max(gaps) > 1e-4
        # Later minibatches' advantages come from a value net already fitted to the earlier ones.
        assert np.abs(stats[True] - stats[False]).max() > 1e-3 and stats[True][1] > 0.1
        # The per-minibatch counts are an output of the minibatch loop: without them, every
        # other metric is the same, bit for bit.
        trainer = ppo_jax.make_trainer(config.replace(recompute_advantages=True, advantage_histogram=False), env)
        _, off = jax.device_get(compile_(trainer.train, key)(key))
        assert set(metrics[True]) - set(off) == {"advantage_hist"}
        for name, value in off.items():
            np.testing.assert_array_equal(metrics[True][name], value, err_msg=name)


# ---- a state-independent (tabular) policy: its distribution, KLs and entropy once per run ----


def per_sample(trainer):
    """The same Trainer evaluating its tabular policy once per sample, as for any network."""
    import dataclasses

    return dataclasses.replace(trainer, networks=dataclasses.replace(trainer.networks, state_independent=False))


def first_minibatch(trainer):
    """One rollout's update batch, and parameters moved off the rollout's so that new != old."""
    state = trainer.init(seed_keys([0])[0])
    _, _, transitions = trainer.rollout(state, jax.random.PRNGKey(1))
    batch, _ = trainer.advantages.batch(None, transitions)
    noise = jax.random.PRNGKey(2)
    params = jax.tree_util.tree_map(lambda x: x + 0.3 * jax.random.normal(noise, x.shape), state.params)
    return params, batch, state.hparams


TABULAR_FAMILIES = [
    ("single-peak", "gaussian"),
    ("single-peak", "beta"),
    ("single-peak", "discretized"),
    ("discrete-bandit", "softmax"),
]


@pytest.mark.parametrize("env_name, policy", TABULAR_FAMILIES)
@pytest.mark.parametrize("objective", ["clip", "kl-forward", "kl-reverse"])
def test_a_tabular_policy_evaluated_once_gives_the_per_sample_loss_and_gradient(env_name, policy, objective):
    """The loss, its metrics and its gradient with the policy's one distribution (the rollout's
    dist params reduced to one) equal those computed sample by sample, to float32 rounding."""
    env = envs.make(env_name)
    config = envs.get_spec(env_name).default_config().replace(policy=policy, objective=objective)
    trainer = ppo_jax.make_trainer(config, env)
    assert trainer.networks.state_independent
    params, batch, hp = first_minibatch(trainer)
    once = {**batch, "dist_params": trainer._one_distribution(batch["dist_params"])}
    assert all(x.ndim == len(s) for x, s in zip(once["dist_params"].values(), trainer.family.param_shapes().values()))
    grad = lambda t, mb: jax.jit(jax.value_and_grad(t._loss, has_aux=True))(params, mb, hp)  # noqa: E731
    (loss, aux), grads = grad(trainer, once)
    (ref_loss, ref_aux), ref_grads = grad(per_sample(trainer), batch)
    # atol: the Beta KL is a difference of lgamma and digamma terms of order 1, so float32 leaves
    # ~1e-6 of it to how XLA fuses the one evaluation and the per-sample ones (kl_beta 3 scales it).
    np.testing.assert_allclose(loss, ref_loss, rtol=1e-5, atol=5e-6)
    assert_trees_close(aux, ref_aux, rtol=1e-5, atol=5e-6)
    scale = max(float(np.max(np.abs(g))) for g in jax.tree_util.tree_leaves(ref_grads))
    assert scale > 1e-3  # a gradient a wrong loss could get wrong
    assert_trees_close(grads, ref_grads, rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.parametrize("policy", ["gaussian", "beta", "discretized"])
def test_a_tabular_policys_update_and_kl_metrics_over_one_update(policy):
    """One iteration of one minibatch update, packed over the three objectives (so both KLs enter
    the loss): the parameters the per-sample computation gives, and the iteration's KL metrics
    equal to the closed-form KLs between the tables before and after, each in its direction. One
    update only: Adam at lr 0.1 turns rounding differences in gradients near 0 into lr-sized
    steps (BATCH above says why)."""
    from ppo_jax.core import distributions as D
    from ppo_jax.core.packing import Packing
    from ppo_jax.run.packed import packed_hparams

    env = envs.make("single-peak")
    base = envs.get_spec("single-peak").default_config().replace(policy=policy, epochs=1, minibatches=1)
    configs = [base.replace(objective=o) for o in ("clip", "kl-forward", "kl-reverse")]
    trainer = ppo_jax.make_trainer(configs[0], env, Packing.of(configs))
    hp = packed_hparams(configs, [[0, 1]] * 3)
    keys = seed_keys([0, 1] * 3)
    start = compile_(jax.vmap(trainer.init), keys, hp)(keys, hp)
    state, metrics = compile_(jax.vmap(lambda s: trainer.run(s, 1)), start)(start)
    reference = per_sample(trainer)
    ref_state, _ = compile_(jax.vmap(lambda s: reference.run(s, 1)), start)(start)
    assert_trees_close(state.params, ref_state.params, rtol=1e-5, atol=1e-6)

    obs = jnp.zeros((1, env.observation_size))
    table = lambda params: trainer._policy_at(params["policy"], obs)  # noqa: E731
    old, new = jax.vmap(table)(start.params), jax.vmap(table)(state.params)
    forward, reverse = (
        jax.vmap(lambda p, q: D.kl(trainer.family, p, q))(old, new),
        jax.vmap(lambda p, q: D.kl(trainer.family, p, q))(new, old),
    )
    # The Beta KL's float32 cancellation (see above) is ~5e-7 here, a tenth of its value after one update.
    atol = 1e-6 if policy == "beta" else 1e-7
    np.testing.assert_allclose(metrics["kl_old_new"][:, 0], forward, rtol=1e-3, atol=atol)
    np.testing.assert_allclose(metrics["kl_new_old"][:, 0], reverse, rtol=1e-3, atol=atol)
    if policy == "gaussian":  # its std moves too, so the two directions differ beyond the tolerance
        assert float(np.max(np.abs(forward - reverse) / reverse)) > 1e-2
