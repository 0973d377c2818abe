"""Packed programs: configurations that differ only in per-run values (ppo_jax.core.packing.PACKED)
trained side by side in one compiled program give, per seed, what each gives alone.

What is guaranteed (docs/design.md, "Determinism and what is bit-identical"): the same program and
shapes give the same run bit for bit, so a packed program run again is itself bit for bit; a run
packed and the same run alone are two programs, which XLA may fuse and round otherwise (more runs
in the vmapped batch, a select between objectives), so they are equal to float rounding: at
iteration 1 within rtol 1e-6, atol 1e-7, and over the tests' 3-4 iterations within rtol 1e-5, atol
1e-6 (PPO carries rounding on: Adam divides a gradient by its own size, see tests/test_train.py's
BATCH). `python -m experiments.benchmarks.packed_rounding` measures the differences on these
set-ups; under the CPU instruction sets XLA may compile for they stay well inside that, though
which packings happen to agree bit for bit depends on the CPU (one of them differed by one float32
ulp on an AVX-512 host where it agreed bit for bit on others). Each packing is also checked to
train its configurations differently, so a select that ignored the per-run choice would fail.
Policy families with an MLP round more (its torso's gradient sums every family's heads, the
others' zeros among them): FAMILIES_FIRST and FAMILIES_LATER give their tolerances.

Also here: the plan (which configurations share a program, and why others do not), a NaN confined
to its configuration, a resumable sweep (finished programs kept, a program cut short resumed from
its checkpoint, bit for bit), the CLI's plan line and `programs_compiled`, and the saved policies
of a program of two families (loaded, evaluated and rendered as the runs alone).

Every program is small (bandits, 3-4 iterations, 2 seeds); each lone run is compiled once per module
(`alone`), and the tests that compile are marked slow.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil

import jax
import numpy as np
import pytest

import envs
import ppo_jax
from ppo_jax.core import packing
from ppo_jax.core.config import ConfigError, PPOConfig
from ppo_jax.run.options import RunOptions
from ppo_jax.run.packed import run_packed
from ppo_jax.run.runner import run_seeds

SEEDS = [0, 1]
OBJECTIVES = ("clip", "kl-forward", "kl-reverse")
# The contract at iteration 1 (see the module docstring).
FIRST_RTOL, FIRST_ATOL = 1e-6, 1e-7
# Over all iterations (packed and alone round apart; docs/design.md gives the measured bound).
ALL_RTOL, ALL_ATOL = 1e-5, 1e-6


def discrete_setup():
    env = envs.make("discrete-bandit", num_actions=10)
    config = envs.get_spec("discrete-bandit").default_config().replace(iterations=4, epochs=2, batch_size=256)
    return env, config


def continuous_setup(policy: str):
    env = envs.make("single-peak")
    config = (
        envs.get_spec("single-peak")
        .default_config()
        .replace(policy=policy, iterations=3, epochs=2, batch_size=256, minibatches=4)
    )
    return env, config


SETUPS = {
    "discrete": discrete_setup,
    "gaussian": lambda: continuous_setup("gaussian"),
    "beta": lambda: continuous_setup("beta"),
    "discretized": lambda: continuous_setup("discretized"),
}


@pytest.fixture(scope="module")
def alone():
    """`alone(setup, config, seeds=SEEDS, **options)`: run_seeds of `config` by itself, each compiled once."""
    cache = {}

    def run(setup: str, config: PPOConfig, seeds=tuple(SEEDS), **options):
        key = (setup, config, tuple(seeds), tuple(sorted(options.items())))
        if key not in cache:
            env, _ = SETUPS[setup]()
            cache[key] = run_seeds(config, env, list(seeds), options=RunOptions(**options))
        return cache[key]

    return run


def assert_same_run(
    packed,
    lone,
    later: tuple[float, float] = (ALL_RTOL, ALL_ATOL),
    first: tuple[float, float] = (FIRST_RTOL, FIRST_ATOL),
) -> None:
    """`packed` (one configuration's share of a packed program) against the same configuration
    alone: the same seeds, length and stop, integer metrics and state leaves (PRNG keys, counters)
    bit for bit, floats to rounding: iteration 1 to `first` (rtol, atol), every iteration and the
    state to `later` (the module's docstring)."""
    assert packed.seeds == lone.seeds
    assert (packed.done, packed.stop_reason, packed.diverged) == (lone.done, lone.stop_reason, lone.diverged)
    assert sorted(packed.metrics) == sorted(lone.metrics)
    for name in lone.metrics:
        p, a = np.asarray(packed.metrics[name]), np.asarray(lone.metrics[name])
        assert p.shape == a.shape, name
        if not np.issubdtype(a.dtype, np.inexact):
            np.testing.assert_array_equal(p, a, err_msg=name)
            continue
        np.testing.assert_allclose(p[:, :1], a[:, :1], rtol=first[0], atol=first[1], err_msg=f"{name} @ 1")
        np.testing.assert_allclose(p, a, rtol=later[0], atol=later[1], err_msg=name)
    leaves_p, tree_p = jax.tree_util.tree_flatten(jax.tree_util.tree_map(raw, packed.state))
    leaves_a, tree_a = jax.tree_util.tree_flatten(jax.tree_util.tree_map(raw, lone.state))
    assert tree_p == tree_a
    for p, a in zip(leaves_p, leaves_a, strict=True):
        p, a = np.asarray(p), np.asarray(a)
        if not np.issubdtype(a.dtype, np.inexact):
            np.testing.assert_array_equal(p, a)
        else:
            np.testing.assert_allclose(p, a, rtol=later[0], atol=later[1])


def raw(x):
    """An array as NumPy can hold it (a PRNG key as its key data)."""
    return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x


def differ(a, b, name: str) -> bool:
    return not np.array_equal(np.asarray(a.metrics[name]), np.asarray(b.metrics[name]))


# ---- 1. every objective of one family in one program --------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("setup", ["discrete", "gaussian"])
def test_each_objective_packed_equals_it_alone_per_seed(setup, alone):
    """clip, kl-forward and kl-reverse in one program: each configuration's seeds compute what that
    configuration alone computes, to rounding (the module's docstring)."""
    env, base = SETUPS[setup]()
    configs = [base.replace(objective=o) for o in OBJECTIVES]
    assert packing.Packing.of(configs).packed and len(packing.group(configs)) == 1
    results = run_packed(configs, env, [SEEDS] * 3)
    assert [r.config.objective for r in results] == list(OBJECTIVES)
    for result in results:
        assert result.program_runs == 3 * len(SEEDS)
        assert_same_run(result, alone(setup, result.config))
    # The objectives do train differently (a select that ignored the per-run choice would not).
    assert differ(results[0], results[1], "policy_loss") and differ(results[1], results[2], "policy_loss")


@pytest.mark.slow
def test_a_packed_program_run_again_is_the_same_bit_for_bit():
    """What is guaranteed bit for bit: the same program and shapes. The discrete bandit's three
    objectives packed, run twice: every metric and state leaf equal, and the configurations apart."""
    env, base = SETUPS["discrete"]()
    configs = [base.replace(objective=o) for o in OBJECTIVES]
    first, again = run_packed(configs, env, [SEEDS] * 3), run_packed(configs, env, [SEEDS] * 3)
    for a, b in zip(first, again, strict=True):
        assert sorted(a.metrics) == sorted(b.metrics)
        for name in a.metrics:
            np.testing.assert_array_equal(np.asarray(a.metrics[name]), np.asarray(b.metrics[name]), err_msg=name)
        leaves_a = jax.tree_util.tree_leaves(jax.tree_util.tree_map(raw, a.state))
        leaves_b = jax.tree_util.tree_leaves(jax.tree_util.tree_map(raw, b.state))
        for x, y in zip(leaves_a, leaves_b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert differ(first[0], first[1], "policy_loss")


@pytest.mark.slow
def test_beta_objectives_packed_equal_them_alone_per_seed(alone):
    """As above for the Beta family, on two objectives (Beta compiles slowest)."""
    env, base = SETUPS["beta"]()
    configs = [base.replace(objective=o) for o in ("clip", "kl-reverse")]
    results = run_packed(configs, env, [SEEDS] * 2)
    for result in results:
        assert_same_run(result, alone("beta", result.config))
    assert differ(results[0], results[1], "policy_loss")


# ---- 2. the packed floats --------------------------------------------------------------------------


@pytest.mark.slow
def test_two_values_of_packed_floats_equal_them_alone(alone):
    """lr and kl_beta differing between configurations of one program (and clip_eps with them):
    each run takes its own configuration's value, not the first configuration's."""
    env, base = SETUPS["discrete"]()
    configs = [
        base,  # lr 0.1, the program's first configuration
        base.replace(lr=0.03, clip_eps=0.05),
        base.replace(objective="kl-forward", kl_beta=0.3),
        base.replace(objective="kl-forward"),  # kl_beta 3.0
    ]
    assert len(packing.group(configs)) == 1
    results = run_packed(configs, env, [SEEDS] * len(configs))
    for result in results:
        assert_same_run(result, alone("discrete", result.config))
    np.testing.assert_allclose(np.asarray(results[1].metrics["lr"]), 0.03, rtol=1e-6)
    assert differ(results[0], results[1], "policy/logits")
    assert differ(results[2], results[3], "policy/logits")


@pytest.mark.slow
def test_packed_floats_alone_in_one_program_are_not_a_packed_choice(alone):
    """Two lr values and nothing else: one program without any select (Packing not `.packed`),
    each run at its own lr, equal to it alone."""
    env, base = SETUPS["discrete"]()
    configs = [base, base.replace(lr=0.03)]
    assert not packing.Packing.of(configs).packed
    results = run_packed(configs, env, [SEEDS, SEEDS])
    for result in results:
        assert_same_run(result, alone("discrete", result.config))
    assert differ(results[0], results[1], "policy/logits")


# ---- 3. the policy families in one program -------------------------------------------------------


# The tolerances at iteration 1 and after it of a program of three families, by network: tabular
# (the bandits' tables, as for other packings) or an MLP with a value net. An MLP's torso sums
# every head's gradient (the other families' zeros among them), which XLA fuses otherwise: its
# bias gradients ~1e-7 apart at the first update (test_a_runs_first_update_among_other_families_is_its_own),
# and at the bandits' lr 0.1 the Beta run's loss ~7e-6 apart over iteration 1's eight updates, its
# update ~1e-3 by iteration 3 (its parameters up to 8e-3 relative), the others' ~1e-6.
FAMILIES_FIRST = {"tabular": (FIRST_RTOL, FIRST_ATOL), "mlp": (1e-5, 1e-6)}
FAMILIES_LATER = {"tabular": (ALL_RTOL, ALL_ATOL), "mlp": (1e-2, 1e-6)}


@pytest.mark.slow
@pytest.mark.parametrize("network", ["tabular", "mlp"])
def test_each_family_packed_equals_it_alone_per_seed(alone, network):
    """Gaussian, Beta and discretized runs (each with its own objective, and evaluated) in one
    program: each holds and learns its own family's parameters (an MLP's torso and its own heads),
    which start as they start alone, and acts, is evaluated and reports as its family alone
    (to rounding: the module's docstring)."""
    env, base = SETUPS["gaussian"]()
    base = base.replace(eval_envs=16)
    if network == "mlp":  # single-peak observes a constant: the torso still feeds every head
        base = base.replace(network="mlp", baseline="value", hidden_sizes=(16, 16))
    configs = [
        base,
        base.replace(policy="beta", objective="kl-reverse"),
        base.replace(policy="discretized", objective="kl-forward", lr=0.03),
    ]
    chosen = packing.Packing.of(configs)
    assert chosen.policies == ("gaussian", "beta", "discretized") and len(packing.group(configs)) == 1
    results = run_packed(configs, env, [SEEDS] * 3)
    for result in results:
        lone = alone(result.config.policy, result.config)
        assert_same_run(result, lone, FAMILIES_LATER[network], FAMILIES_FIRST[network])
        assert np.all(np.isfinite(np.asarray(result.metrics["eval_return"])[:, -1]))
    beta_heads = sorted(results[1].state.params["policy"]["params"])
    if network == "tabular":
        # Each run's tables are its family's alone: the Gaussian's loc and log-std, no Beta table.
        assert {"policy/loc", "policy/log_scale", "policy_std"} <= set(results[0].metrics)
        assert not any(name in results[0].metrics for name in ("policy/alpha_raw", "policy/logits", "policy_alpha"))
        assert beta_heads == ["alpha_raw", "beta_raw"]
    else:
        assert beta_heads == ["MLP_0", "alpha_raw", "beta_raw"]


def mlp_families_setup():
    env, base = SETUPS["gaussian"]()
    base = base.replace(network="mlp", baseline="value", hidden_sizes=(16, 16))
    return env, [base, base.replace(policy="beta", objective="kl-reverse"), base.replace(policy="discretized")]


@pytest.mark.slow
def test_a_runs_first_update_among_other_families_is_its_own():
    """The Beta run's first rollout and first minibatch's loss in a program of three families
    equal the run's alone bit for bit; its gradient too, but for the MLP torso's biases, whose
    batch sums add the other families' heads' zero contributions in another order (~1e-7)."""
    from ppo_jax.core.train import Hyperparams, make_trainer
    from ppo_jax.run.runtime import compiler_options

    env, configs = mlp_families_setup()
    hp = Hyperparams.from_config(configs[1])

    def first_update(trainer):
        def one(key):
            state = trainer.init(key, hp)
            _, scaler, tr = trainer.rollout(state, jax.random.split(state.key, 3)[1])
            batch, _ = trainer.advantages.batch(state.params["value"], tr)
            minibatch = jax.tree_util.tree_map(lambda x: x[: configs[1].minibatch_size], batch)
            (loss, aux), grads = jax.value_and_grad(trainer._loss, has_aux=True)(state.params, minibatch, hp)
            return tr.log_prob, loss, aux, grads

        keys = ppo_jax.seed_keys(SEEDS)
        return jax.jit(jax.vmap(one)).lower(keys).compile(compiler_options())(keys)

    alone_out = first_update(make_trainer(configs[1], env))
    packed_out = first_update(make_trainer(configs[0], env, packing.Packing.of(configs)))
    for a, p in zip(alone_out[:3], packed_out[:3], strict=True):
        jax.tree_util.tree_map(np.testing.assert_array_equal, p, a)
    packed_grads = dict(jax.tree_util.tree_flatten_with_path(packed_out[3])[0])
    for path, grad in jax.tree_util.tree_flatten_with_path(alone_out[3])[0]:
        np.testing.assert_allclose(packed_grads.pop(path), grad, rtol=1e-6, atol=1e-12, err_msg=str(path))
    # The rest is the other families' heads, which get no gradient: Adam leaves them where they start.
    assert packed_grads and all(not np.any(g) for g in packed_grads.values())


# ---- 4. the packed choices: reward scaling and advantage normalisation -----------------------------

# The KL objective weighs the advantage against the KL penalty, so the advantages' scale changes
# what it learns (the clipped objective's gradient only scales with it, and Adam undoes a scale);
# without normalisation the reward scaling reaches the advantages.
_SCALING_BASE = dict(objective="kl-reverse", normalize_advantages=False)
SCALINGS = {
    "none": dict(_SCALING_BASE, reward_scaling="none"),
    "constant": dict(_SCALING_BASE, reward_scaling="constant", reward_scale=10.0),
    "return-std": dict(_SCALING_BASE, reward_scaling="return-std"),
    "normalised": dict(_SCALING_BASE, reward_scaling="none", normalize_advantages=True),
}


@pytest.fixture(scope="module")
def scalings():
    env, base = SETUPS["discrete"]()
    configs = [base.replace(**changes) for changes in SCALINGS.values()]
    chosen = packing.Packing.of(configs)
    assert chosen.reward_scalings == ("none", "constant", "return-std")
    assert chosen.normalize_advantages == (False, True)
    return dict(zip(SCALINGS, run_packed(configs, env, [SEEDS] * len(configs)), strict=True))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCALINGS))
def test_reward_scaling_and_normalisation_packed_equal_them_alone(scalings, alone, name):
    result = scalings[name]
    assert_same_run(result, alone("discrete", result.config))


@pytest.mark.slow
def test_reward_scaling_and_normalisation_variants_learn_differently(scalings):
    """The variants differ from each other, so the equalities above would catch a select that
    gave every run the program's first choice."""
    names = list(scalings)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert differ(scalings[a], scalings[b], "policy/logits"), (a, b)
    # The rewards as reported are the env's, whatever the scaling: equal where the policies still are.
    np.testing.assert_array_equal(
        np.asarray(scalings["none"].metrics["reward"])[:, 0], np.asarray(scalings["constant"].metrics["reward"])[:, 0]
    )
    # The advantage histogram counts the z-score whether or not the loss normalises: the first
    # rollout (the initial policy's) gives the same counts with normalisation off and on.
    hist = {name: np.asarray(scalings[name].metrics["advantage_hist"]) for name in ("none", "normalised")}
    np.testing.assert_array_equal(hist["none"][:, 0], hist["normalised"][:, 0])
    assert not np.array_equal(hist["none"][:, 1:], hist["normalised"][:, 1:])  # then they learn apart


# ---- 5. the plan: which configurations share a program ---------------------------------------------


def test_configurations_differing_in_shapes_are_separate_programs():
    _, gaussian = SETUPS["gaussian"]()
    beta = gaussian.replace(policy="beta")
    contextual = envs.get_spec("contextual-bandit").default_config()
    assert packing.group([gaussian, beta.replace(epochs=3), gaussian.replace(lr=0.01), beta]) == [[0, 2, 3], [1]]
    assert packing.group([contextual, contextual.replace(hidden_sizes=(32,))]) == [[0], [1]]
    assert packing.group([gaussian, gaussian.replace(num_envs=32)]) == [[0], [1]]
    assert packing.group([gaussian, gaussian.replace(batch_size=128)]) == [[0], [1]]
    assert packing.split_reasons(gaussian, beta) == []
    # A family's own options change its shapes or code, so they split even runs of other families.
    assert packing.split_reasons(gaussian, beta.replace(discrete_bins=11, tanh_squash=True)) == [
        "discrete_bins",
        "tanh_squash",
    ]
    assert packing.split_reasons(contextual, contextual.replace(hidden_sizes=(32,), epochs=2)) == [
        "epochs",
        "hidden_sizes",
    ]
    assert packing.split_reasons(gaussian, gaussian.replace(num_envs=32, batch_size=128)) == [
        "batch_size",
        "num_envs",
    ]


def test_configurations_differing_in_packed_values_are_one_program():
    _, base = SETUPS["discrete"]()
    variants = [
        base,
        base.replace(objective="kl-forward"),
        base.replace(policy="gaussian"),  # no program of the discrete bandit has it, but it packs
        base.replace(objective="none", lr=0.01),
        base.replace(reward_scaling="return-std", normalize_advantages=False),
        base.replace(reward_scaling="constant", reward_scale=3.0, clip_eps=0.1, kl_beta=1.0, entropy_coef=0.01),
    ]
    assert packing.group(variants) == [[0, 1, 2, 3, 4, 5]]
    assert all(packing.split_reasons(base, v) == [] for v in variants)
    chosen = packing.Packing.of(variants)
    # Each set in the fixed order of ppo_jax.core.config, whatever the configurations' order.
    assert chosen == packing.Packing(
        objectives=("clip", "kl-forward", "none"),
        policies=("gaussian", "softmax"),
        reward_scalings=("none", "constant", "return-std"),
        normalize_advantages=(False, True),
    )
    assert chosen.packed
    assert packing.Packing.of(list(reversed(variants))) == chosen
    assert not packing.Packing.of([base]).packed
    assert not packing.Packing.of([base, base.replace(lr=0.01, kl_beta=1.0)]).packed
    assert packing.Packing.of([base, base.replace(normalize_advantages=False)]).packed
    assert packing.Packing.of([base, base.replace(policy="gaussian")]).packed


def test_the_plan_says_what_packs_and_what_splits():
    _, gaussian = SETUPS["gaussian"]()
    configs = [
        gaussian,
        gaussian.replace(policy="beta"),
        gaussian.replace(objective="kl-reverse"),
        gaussian.replace(policy="beta", epochs=3),
    ]
    lines = packing.describe(configs, packing.group(configs))
    assert lines == [
        "program 1 of 2: clip/gaussian, clip/beta, kl-reverse/gaussian (packed: objective, policy per run)",
        "program 2 of 2: clip/beta (one configuration)",
        "separate programs, as they differ in: epochs",
    ]
    assert packing.describe([gaussian], [[0]]) == ["program 1 of 1: clip/gaussian (one configuration)"]


def test_run_packed_refuses_configurations_that_cannot_share_a_program():
    env, gaussian = SETUPS["gaussian"]()
    with pytest.raises(ConfigError) as err:
        run_packed([gaussian, gaussian.replace(policy="beta", epochs=3)], env, [SEEDS, SEEDS])
    message = str(err.value)
    assert "\n" not in message and "differing in epochs cannot share a program" in message
    with pytest.raises(ConfigError, match="one seed list each"):
        run_packed([gaussian, gaussian.replace(lr=0.01)], env, [SEEDS])


def test_packed_hyperparams_carry_each_configurations_values_once_per_seed():
    from ppo_jax.core.config import choice_index
    from ppo_jax.run.packed import packed_hparams

    _, base = SETUPS["discrete"]()
    configs = [base, base.replace(objective="kl-reverse", lr=0.02, reward_scaling="constant", reward_scale=5.0)]
    configs.append(configs[1].replace(policy="gaussian"))
    hp = packed_hparams(configs, [[0, 1, 2], [7], [8]])
    np.testing.assert_allclose(np.asarray(hp.lr), [0.1, 0.1, 0.1, 0.02, 0.02], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hp.reward_scale), [1.0, 1.0, 1.0, 5.0, 5.0])
    assert np.asarray(hp.objective).tolist() == [0, 0, 0] + [choice_index("objective", "kl-reverse")] * 2
    softmax, gaussian = (choice_index("policy", p) for p in ("softmax", "gaussian"))
    assert np.asarray(hp.policy).tolist() == [softmax] * 4 + [gaussian]
    assert np.asarray(hp.reward_scaling).tolist() == [0, 0, 0] + [choice_index("reward_scaling", "constant")] * 2
    assert np.asarray(hp.normalize_advantages).tolist() == [True] * 5


def test_a_sweep_packs_its_families_and_splits_what_changes_shapes():
    from ppo_jax.study.sweep import Configuration, Sweep, group_programs

    sweep = _two_program_sweep(Configuration, Sweep)
    programs = group_programs(sweep)
    assert [[c.name for c in p.configurations] for p in programs] == [
        ["clip_gaussian", "clip_beta"],
        ["kl-reverse_gaussian", "kl-reverse_beta"],
    ]
    assert len({p.id for p in programs}) == 2


def after_one_chunk():
    """A sweep's `should_stop` that lets the first program it starts run one chunk: it is asked
    once before a program starts, then before each chunk's dispatch."""
    asked = []

    def should_stop() -> bool:
        asked.append(1)
        return len(asked) > 2

    return should_stop


def _two_program_sweep(Configuration, Sweep, seeds=(0, 1), experiment="packing-test"):
    """Gaussian and Beta, clip and kl-reverse: two programs (the KL runs take two epochs), each of
    two families."""
    _, base = continuous_setup("gaussian")
    base = base.replace(iterations=4, epochs=1, batch_size=128, minibatches=2)
    configurations = tuple(
        Configuration(
            f"{objective}_{policy}",
            {"objective": objective, "policy": policy},
            "single-peak",
            {},
            base.replace(policy=policy, objective=objective, epochs=1 if objective == "clip" else 2),
            tuple(seeds),
        )
        for policy in ("gaussian", "beta")
        for objective in ("clip", "kl-reverse")
    )
    return Sweep(experiment, configurations)


# ---- 6. a NaN stops its own configuration only ---------------------------------------------------


@pytest.mark.slow
def test_a_diverging_configuration_stops_alone_and_the_others_run_on(alone):
    """One update per iteration at lr 1e30: the Gaussian's loc jumps to ~1e30 and iteration 2 is
    NaN. Packed first (the program is built from the first configuration) beside a healthy one,
    checked after every iteration (chunk 1)."""
    env, base = SETUPS["gaussian"]()
    healthy = base.replace(iterations=4, epochs=1, batch_size=128, minibatches=1)
    sick = healthy.replace(lr=1e30)
    sick_alone = alone("gaussian", sick, chunk=1)
    assert sick_alone.stop_reason == "diverged" and 1 < sick_alone.done < healthy.iterations
    assert sick_alone.diverged == {0: 2, 1: 2}

    sick_packed, healthy_packed = run_packed([sick, healthy], env, [SEEDS, SEEDS], RunOptions(chunk=1))
    healthy_alone = alone("gaussian", healthy, chunk=1)
    assert healthy_packed.completed and healthy_packed.done == healthy.iterations
    assert np.asarray(healthy_packed.metrics["episode_return"]).shape == (len(SEEDS), healthy.iterations)
    assert_same_run(healthy_packed, healthy_alone)

    assert sick_packed.stop_reason == "diverged" and not sick_packed.completed
    assert sick_packed.done == sick_alone.done
    assert sick_packed.diverged == sick_alone.diverged
    for name, value in sick_alone.metrics.items():
        packed_value = np.asarray(sick_packed.metrics[name])
        assert packed_value.shape == np.asarray(value).shape, name
        np.testing.assert_allclose(packed_value, value, rtol=ALL_RTOL, atol=ALL_ATOL, equal_nan=True, err_msg=name)


# ---- 7. a sweep resumes ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep_runs(tmp_path_factory):
    """The two-program sweep uninterrupted; stopped after its first program and rerun into the same
    folder; cut short after the first program's first chunk (with checkpoints) and rerun."""
    from ppo_jax.study.runner import run_sweep
    from ppo_jax.study.sweep import Configuration, Sweep

    sweep = _two_program_sweep(Configuration, Sweep)
    whole = run_sweep(sweep, log=lambda line: None)

    stopped_out = tmp_path_factory.mktemp("stopped") / "out"
    first_log, second_log = [], []
    # sweep.json is first written when the first program has finished.
    # The stopped and cut runs go one program at a time, so that they stop where this order puts them.
    first = run_sweep(
        sweep, log=first_log.append, out=stopped_out, should_stop=(stopped_out / "sweep.json").exists, workers=1
    )
    files = {c.name: stopped_out / "metrics" / f"{c.name}.npz" for c in sweep.configurations}
    before = {name: (f.stat().st_mtime_ns, f.read_bytes()) for name, f in files.items() if f.exists()}
    second = run_sweep(sweep, log=second_log.append, out=stopped_out)
    after = {name: (f.stat().st_mtime_ns, f.read_bytes()) for name, f in files.items() if f.exists()}

    cut_out = tmp_path_factory.mktemp("cut") / "out"
    cut = run_sweep(
        sweep, log=lambda line: None, out=cut_out, should_stop=after_one_chunk(), checkpoints_per_run=2, workers=1
    )
    cut_copy = tmp_path_factory.mktemp("cut-copy") / "out"
    shutil.copytree(cut_out, cut_copy)
    cut_log = []
    resumed = run_sweep(sweep, log=cut_log.append, out=cut_out, checkpoints_per_run=2)
    return dict(
        sweep=sweep,
        whole=whole,
        stopped_out=stopped_out,
        first=first,
        second=second,
        first_log=first_log,
        second_log=second_log,
        before=before,
        after=after,
        cut=cut,
        cut_copy=cut_copy,
        resumed=resumed,
        cut_log=cut_log,
    )


def assert_same_sweep_metrics(a, b) -> None:
    assert sorted(a.metrics) == sorted(b.metrics)
    for name in a.metrics:
        assert sorted(a.metrics[name]) == sorted(b.metrics[name])
        for metric in a.metrics[name]:
            np.testing.assert_array_equal(a.metrics[name][metric], b.metrics[name][metric], err_msg=(name, metric))


@pytest.mark.slow
def test_a_stopped_sweep_keeps_its_finished_program_and_runs_the_rest(sweep_runs):
    from ppo_jax.core import advantage_histogram
    from ppo_jax.study.results_folder import load_sweep
    from ppo_jax.study.sweep import group_programs

    sweep, first, second = sweep_runs["sweep"], sweep_runs["first"], sweep_runs["second"]
    programs = group_programs(sweep)
    done_first = [c.name for c in programs[0].configurations]
    assert sorted(first.metrics) == sorted(done_first)  # the second program never started
    assert sorted(sweep_runs["before"]) == sorted(done_first)
    kept = [line for line in sweep_runs["second_log"] if "done in an earlier run, kept" in line]
    assert len(kept) == 1 and programs[0].id in kept[0], sweep_runs["second_log"]
    assert any(f"program 1/2 {programs[0].id}" in line and "done earlier" in line for line in sweep_runs["second_log"])
    assert not any("done in an earlier run" in line for line in sweep_runs["first_log"])
    for name in done_first:  # the kept results are the first run's, unchanged
        before = np.load(io.BytesIO(sweep_runs["before"][name][1]))
        # The file also records the advantage histogram's bins, which load_sweep checks and leaves out.
        np.testing.assert_array_equal(before[advantage_histogram.EDGES_NAME], advantage_histogram.EDGES)
        for metric in set(before.files) - {advantage_histogram.EDGES_NAME}:
            np.testing.assert_array_equal(second.metrics[name][metric], before[metric])
    assert_same_sweep_metrics(second, sweep_runs["whole"])
    assert_same_sweep_metrics(load_sweep(sweep_runs["stopped_out"]), sweep_runs["whole"])
    # In the folder's order: the kept program's configurations, then the ones this run added.
    assert [c.name for c in second.sweep.configurations] == [c.name for p in programs for c in p.configurations]


@pytest.mark.slow
def test_a_resumed_sweep_does_not_rewrite_the_kept_programs_files(sweep_runs):
    for name, (mtime, data) in sweep_runs["before"].items():
        assert sweep_runs["after"][name] == (mtime, data), name


@pytest.mark.slow
def test_a_program_cut_short_resumes_from_its_checkpoint_bit_for_bit(sweep_runs):
    from ppo_jax.study.sweep import group_programs

    sweep, cut, resumed = sweep_runs["sweep"], sweep_runs["cut"], sweep_runs["resumed"]
    programs = group_programs(sweep)
    assert sorted(cut.metrics) == sorted(c.name for c in programs[0].configurations)
    assert all(cut.timing[name]["iterations_done"] == 1 for name in cut.metrics)
    assert any("resuming from its newest checkpoint" in line for line in sweep_runs["cut_log"]), sweep_runs["cut_log"]
    assert not any("done in an earlier run" in line for line in sweep_runs["cut_log"])
    assert all(resumed.timing[c.name]["resumed_from"] == 1 for c in programs[0].configurations)
    assert all(resumed.timing[c.name]["resumed_from"] == 0 for c in programs[1].configurations)
    assert_same_sweep_metrics(resumed, sweep_runs["whole"])


@pytest.mark.slow
def test_a_program_resumed_and_cut_short_again_has_its_longer_metrics_to_save(tmp_path):
    """Two commands into one folder, each stopped after one chunk of the first program and saved as
    `ppo-jax experiment` saves (the metrics of what `saved` does not name): the second resumed the
    first's checkpoint, so its metrics are longer than the first's files and must not count as saved."""
    from ppo_jax.study.results_folder import load_sweep, save_sweep
    from ppo_jax.study.runner import run_sweep
    from ppo_jax.study.sweep import Configuration, Sweep, group_programs

    sweep = _two_program_sweep(Configuration, Sweep)
    first = group_programs(sweep)[0]
    out = tmp_path / "out"
    for command in (1, 2):
        result = run_sweep(
            sweep, log=lambda line: None, out=out, should_stop=after_one_chunk(), checkpoints_per_run=2, workers=1
        )
        assert all(result.timing[c.name]["iterations_done"] == command for c in first.configurations)
        for name in result.saved:  # what it calls saved is what the folder's files hold
            with np.load(out / "metrics" / f"{name}.npz") as f:
                np.testing.assert_array_equal(f["episode_return"], result.metrics[name]["episode_return"])
        save_sweep(result, out, only=set(result.metrics) - set(result.saved))
    held = load_sweep(out)
    for c in first.configurations:
        assert held.timing[c.name]["iterations_done"] == 2
        assert held.metrics[c.name]["episode_return"].shape == (len(c.seeds), 2)


@pytest.mark.slow
def test_a_rerun_with_another_set_up_into_the_same_folder_is_refused(sweep_runs):
    from ppo_jax.study.runner import run_sweep
    from ppo_jax.study.sweep import Configuration, Sweep

    other = _two_program_sweep(Configuration, Sweep, seeds=(0, 1, 2))
    with pytest.raises(ConfigError) as err:
        run_sweep(other, log=lambda line: None, out=sweep_runs["stopped_out"])
    message = str(err.value)
    assert "\n" not in message and "clip_gaussian" in message and "another set-up" in message
    with pytest.raises(ConfigError, match="holds results of 'packing-test'"):
        run_sweep(
            dataclasses.replace(other, experiment="another"), log=lambda line: None, out=sweep_runs["stopped_out"]
        )


@pytest.mark.slow
def test_a_program_cut_short_is_not_resumed_under_another_set_up(sweep_runs):
    """The cut folder (a checkpoint, no sweep.json yet) rerun with other seeds of the same count:
    the checkpoint holds the other seeds' runs, so resuming it would label them with these seeds."""
    from ppo_jax.study.runner import run_sweep
    from ppo_jax.study.sweep import Configuration, Sweep

    other = _two_program_sweep(Configuration, Sweep, seeds=(5, 6))
    with pytest.raises(ConfigError) as err:
        run_sweep(other, log=lambda line: None, out=sweep_runs["cut_copy"], checkpoints_per_run=2)
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_a_program_with_a_diverged_configuration_is_kept_by_a_rerun(tmp_path):
    from ppo_jax.study.runner import run_sweep
    from ppo_jax.study.sweep import Configuration, Sweep

    _, base = SETUPS["gaussian"]()
    healthy = base.replace(iterations=4, epochs=1, batch_size=128, minibatches=1)
    configurations = tuple(
        Configuration(name, {"lr": config.lr}, "single-peak", {}, config, tuple(SEEDS))
        for name, config in (("healthy", healthy), ("sick", healthy.replace(lr=1e30)))
    )
    sweep = Sweep("packing-test-divergence", configurations)
    first = run_sweep(sweep, log=lambda line: None, out=tmp_path / "out")
    assert first.timing["sick"]["iterations_done"] == 2 and first.timing["healthy"]["iterations_done"] == 4
    log = []
    run_sweep(sweep, log=log.append, out=tmp_path / "out")
    assert any("done in an earlier run, kept" in line for line in log), log


# ---- 8. the CLI --------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_objective_all_compiles_one_program(tmp_path, capsys):
    from ppo_jax.cli import main as cli

    out = tmp_path / "out"
    argv = ["train", "discrete-bandit", "--objective", "all", "--seeds", "3", "--iterations", "3"]
    assert cli.main(argv + ["--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "program 1 of 1: clip/softmax, kl-forward/softmax, kl-reverse/softmax (packed: objective per run)" in printed
    comparison = json.loads((out / "comparison.json").read_text())
    assert comparison["programs_compiled"] == 1
    assert [s["objective"] for s in comparison["runs"]] == ["clip", "kl-forward", "kl-reverse"]
    assert [s["program"] for s in comparison["runs"]] == [0, 0, 0]


@pytest.mark.slow
def test_cli_two_policy_families_compile_one_program_and_save_each_runs_own_policy(tmp_path, capsys, alone):
    from ppo_jax.cli import main as cli
    from ppo_jax.cli.eval import evaluate_run
    from ppo_jax.io.run_writer import save_run

    out = tmp_path / "out"
    argv = ["train", "single-peak", "--objective", "clip,kl-reverse", "--policy", "gaussian,beta", "--seeds", "2"]
    argv += ["--iterations", "3", "--set", "batch_size=128", "--set", "minibatches=2", "--set", "epochs=1"]
    assert cli.main(argv + ["--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "program 1 of 1: clip/gaussian, kl-reverse/gaussian, clip/beta, kl-reverse/beta (packed: " in printed
    assert "objective, policy per run)" in printed and "separate programs" not in printed
    comparison = json.loads((out / "comparison.json").read_text())
    assert comparison["programs_compiled"] == 1
    assert [s["program"] for s in comparison["runs"]] == [0, 0, 0, 0]
    assert [s["policy"] for s in comparison["runs"]] == ["gaussian", "gaussian", "beta", "beta"]

    # Each run folder's saved policy is its own family's, and loads, acts and evaluates as the
    # same configuration trained alone (written by save_run, as ppo-jax train writes it).
    env = envs.make("single-peak")
    for name in ("clip_gaussian", "clip_beta"):
        run = out / name
        config = PPOConfig.from_dict(json.loads((run / "config.json").read_text())["ppo"])
        lone = alone(config.policy, config, seeds=(0, 1))
        alone_run = save_run(lone, env, tmp_path / f"alone-{name}", env_name="single-peak")
        for seed in (0, 1):
            packed_policy, lone_policy = ppo_jax.load_policy(run, seed), ppo_jax.load_policy(alone_run, seed)
            assert packed_policy.family == lone_policy.family and packed_policy.family.name == config.policy
            same = jax.tree_util.tree_map(
                lambda a, b: np.allclose(a, b, rtol=ALL_RTOL, atol=ALL_ATOL),
                packed_policy.params,
                lone_policy.params,
            )
            assert jax.tree_util.tree_structure(same) == jax.tree_util.tree_structure(lone_policy.params)
            assert all(jax.tree_util.tree_leaves(same)), name
            obs, key = np.zeros((64, env.observation_size), np.float32), jax.random.key(seed)
            np.testing.assert_allclose(
                np.asarray(packed_policy(obs, key, deterministic=False)),
                np.asarray(lone_policy(obs, key, deterministic=False)),
                rtol=ALL_RTOL,
                atol=ALL_ATOL,
            )
        packed_eval, lone_eval = (evaluate_run(r, 64, True, 3)["per_seed"] for r in (run, alone_run))
        np.testing.assert_allclose(
            [r["mean_return"] for r in packed_eval], [r["mean_return"] for r in lone_eval], rtol=1e-6, atol=1e-7
        )
    assert cli.main(["eval", str(out), "--episodes", "16"]) == 0
    assert json.loads((out / "clip_beta" / "eval.json").read_text())["policy"] == "beta"
    assert cli.main(["render", str(out / "clip_beta"), "--out", str(tmp_path / "beta.png")]) == 0
    assert (tmp_path / "beta.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
