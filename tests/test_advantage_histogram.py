"""The advantage histogram (ppo_jax.core.advantage_histogram, the metric `advantage_hist`): the counts are
numpy.histogram's over the same edges, a run's are those of its batch's z-scored advantages, and
recording them changes no other metric.

The runs are a Gaussian bandit (single-peak: continuous rewards, so the z-scores spread over the
bins) of 3 iterations of 64 samples, with and without advantage normalisation packed in one
program, and a double-peak bandit whose advantages an MLP value net estimates per minibatch
(recompute_advantages); each with the histogram on and off.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import ppo_jax
from ppo_jax.core import advantage_histogram as H
from ppo_jax.core.advantages import normalize

SEEDS = [0, 1]


def test_the_bins_are_forty_of_a_quarter_over_plus_minus_five_and_two_overflow_bins():
    assert H.BINS == 42 and H.EDGES[0] == -np.inf and H.EDGES[-1] == np.inf
    np.testing.assert_array_equal(np.diff(H.EDGES[1:-1]), 0.25)
    assert (H.EDGES[1], H.EDGES[-2]) == (-5.0, 5.0)
    np.testing.assert_array_equal(H.EDGES.astype(np.float32), H.EDGES)  # exact in float32


def test_counts_are_numpy_histograms_counts_edges_and_infinities_included():
    rng = np.random.default_rng(0)
    # Spread past the overflow edges, every edge itself (a value on an edge counts in the bin above
    # it), the float32 just below each edge, and both infinities. Not the one below 0: a denormal,
    # which XLA's CPU code flushes to 0 (a z-score that small counts as 0).
    edges = H.INNER_EDGES.astype(np.float32)
    below = np.nextafter(edges[edges != 0], np.float32(-np.inf))
    z = np.concatenate([rng.normal(scale=2.5, size=3000), edges, below, [np.inf, -np.inf, 9.0, -9.0, 0.0]]).astype(
        np.float32
    )
    got = np.asarray(jax.jit(H.counts)(jnp.asarray(z.reshape(2, -1))))  # any shape: flattened
    expected, _ = np.histogram(z, H.EDGES)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, expected)
    assert got[0] > 0 and got[-1] > 0  # both overflow bins in use
    with_nan = np.asarray(H.counts(jnp.asarray(np.append(z, np.nan))))
    np.testing.assert_array_equal(with_nan, expected)  # NaN is in no bin, as numpy leaves it out


def test_normalized_counts_count_the_losss_z_score():
    a = jnp.asarray(np.random.default_rng(1).gamma(0.5, 3.0, size=(16, 8)), jnp.float32)  # skewed, not z-scored
    expected, _ = np.histogram(np.asarray(normalize(a)), H.EDGES)
    np.testing.assert_array_equal(np.asarray(H.normalized_counts(a)), expected)


# ---- runs ----------------------------------------------------------------------------------------


def _bandit():
    env = envs.make("single-peak")
    config = envs.get_spec("single-peak").default_config().replace(iterations=3, batch_size=64, minibatches=4, epochs=2)
    return env, config


def _minibatch_mode():
    env = envs.make("double-peak")
    config = (
        envs.get_spec("double-peak")
        .default_config()
        .replace(
            iterations=3,
            batch_size=64,
            num_envs=16,
            epochs=2,
            minibatches=4,
            unroll_length=2,
            network="mlp",
            baseline="value",
            recompute_advantages=True,
        )
    )
    return env, config


@pytest.fixture(scope="module")
def runs():
    """name -> (config, metrics): the bandit with advantage normalisation and without (one packed
    program), and the per-minibatch mode; each also with the histogram off (`NAME-off`)."""
    from ppo_jax.run.packed import run_packed

    out = {}
    for suffix, changes in {"": {}, "-off": {"advantage_histogram": False}}.items():
        env, config = _bandit()
        configs = [config.replace(**changes), config.replace(normalize_advantages=False, **changes)]
        normalised, unnormalised = run_packed(configs, env, [SEEDS, SEEDS])
        out["bandit" + suffix] = (configs[0], normalised.metrics)
        out["bandit-unnormalised" + suffix] = (configs[1], unnormalised.metrics)
        env, config = _minibatch_mode()
        config = config.replace(**changes)
        out["minibatch" + suffix] = (config, ppo_jax.run_seeds(config, env, SEEDS).metrics)
    return out


def first_batch_z_scores(config, env, seeds):
    """[seeds, batch] z-scored advantages of each seed's first iteration, from the trainer's own
    pieces and keys (as Trainer._iteration splits them)."""
    trainer = ppo_jax.make_trainer(config, env)

    def one(key):
        state = trainer.init(key)
        _, unroll_key, _ = jax.random.split(state.key, 3)
        _, _, transitions = trainer.rollout(state, unroll_key)
        batch, _ = trainer.advantages.batch(state.params.get("value"), transitions)
        return normalize(batch["advantages"])

    return np.asarray(jax.jit(jax.vmap(one))(ppo_jax.seed_keys(seeds)))


@pytest.mark.slow
def test_a_runs_histogram_is_numpys_of_its_batchs_normalised_advantages(runs):
    config, metrics = runs["bandit"]
    env, _ = _bandit()
    hist = metrics[H.METRIC]
    assert hist.shape == (len(SEEDS), config.iterations, H.BINS) and hist.dtype == np.int32
    np.testing.assert_array_equal(hist.sum(axis=-1), config.batch_size)  # every sample, once
    for s, z in enumerate(first_batch_z_scores(config, env, SEEDS)):
        expected, _ = np.histogram(z, H.EDGES)
        np.testing.assert_array_equal(hist[s, 0], expected)
        assert np.count_nonzero(expected) > 5  # spread over the bins, not one spike
    assert not np.array_equal(hist[:, 1], hist[:, 0])  # each iteration its own batch


@pytest.mark.slow
def test_without_advantage_normalisation_the_histogram_is_still_of_the_z_score(runs):
    # The first rollout is the initial policy's either way, so its z-scores and their counts are the
    # same; what the loss then does with the raw advantages moves the later iterations apart.
    normalised, unnormalised = runs["bandit"][1], runs["bandit-unnormalised"][1]
    np.testing.assert_array_equal(unnormalised[H.METRIC][:, 0], normalised[H.METRIC][:, 0])
    assert not np.array_equal(unnormalised["advantage_std"][:, 0], 1.0)  # the raw advantages' std


@pytest.mark.slow
def test_per_minibatch_advantages_count_each_sample_once(runs):
    # Two epochs of four minibatches: the first epoch's minibatches hold every sample once.
    config, metrics = runs["minibatch"]
    hist = metrics[H.METRIC]
    assert hist.shape == (len(SEEDS), config.iterations, H.BINS)
    np.testing.assert_array_equal(hist.sum(axis=-1), config.batch_size)
    assert np.count_nonzero(hist[0, 0]) > 5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bandit", "bandit-unnormalised", "minibatch"])
def test_recording_the_histogram_changes_no_other_metric_bit_for_bit(runs, name):
    on, off = runs[name][1], runs[f"{name}-off"][1]
    assert H.METRIC not in off and set(on) - set(off) == {H.METRIC}
    for metric, value in off.items():
        np.testing.assert_array_equal(on[metric], value, err_msg=metric)
