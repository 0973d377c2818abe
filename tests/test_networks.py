"""Network initialisation: the orthogonal scheme's gains, and seeds initialised one at a time under vmap.

Why the second matters: jaxlib 0.10.2's CPU QR kernel splits a batch into tasks on XLA's 2-thread
intra-op pool and blocks until they finish, and several concurrent batched QRs deadlocked CI
(see ppo_jax.core.networks.init_one_at_a_time).
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax import PPOConfig
from ppo_jax.core.distributions import make_family
from ppo_jax.core.networks import init_one_at_a_time, make_networks
from ppo_jax.core.spaces import Box

OBS = 11
CONFIG = PPOConfig(network="mlp", baseline="value", hidden_sizes=(64, 64), policy="gaussian")


def _networks():
    return make_networks(CONFIG, make_family(CONFIG, Box(low=-np.ones(3), high=np.ones(3))))


def test_orthogonal_layers_have_their_gains():
    params = _networks().init(jax.random.key(0), OBS)
    hidden = np.asarray(params["policy"]["params"]["MLP_0"]["Dense_1"]["kernel"])  # 64 x 64: square
    np.testing.assert_allclose(hidden.T @ hidden, 2.0 * np.eye(64), atol=1e-5)  # gain sqrt 2
    value_head = np.asarray(params["value"]["params"]["Dense_0"]["kernel"])  # 64 x 1, gain 1
    np.testing.assert_allclose(np.linalg.norm(value_head), 1.0, rtol=1e-5)


def test_vmapped_init_equals_each_seed_alone_bit_for_bit():
    networks = _networks()
    keys = jax.random.split(jax.random.key(3), 4)
    together = jax.jit(jax.vmap(lambda k: networks.init(k, OBS)))(keys)
    for i in range(4):
        alone = networks.init(keys[i], OBS)
        jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b)), together, alone)


def test_vmapped_init_holds_no_batched_qr_even_nested():
    networks = _networks()
    keys = jax.random.split(jax.random.key(0), (2, 3))
    text = jax.jit(jax.vmap(jax.vmap(lambda k: networks.init(k, OBS)))).lower(keys).as_text()
    qr_calls = [line for line in text.splitlines() if "geqrf" in line]
    assert qr_calls, "the orthogonal initialiser's QR should appear in the program"
    batch_dims = {int(n) for line in qr_calls for n in re.findall(r'num_batch_dims = "(\d+)"', line)}
    assert batch_dims == {0}, qr_calls[:2]


def test_an_unbatched_key_is_initialised_once_and_broadcast():
    # vmap over something other than the key (a batch of inputs) leaves the key unbatched.
    init = init_one_at_a_time(lambda k: jax.random.normal(k, (3,)))
    out = jax.vmap(lambda k, x: init(k) + x, in_axes=(None, 0))(jax.random.key(0), jnp.zeros((5, 3)))
    np.testing.assert_array_equal(np.asarray(out), np.broadcast_to(np.asarray(init(jax.random.key(0))), (5, 3)))


def test_lecun_uniform_kernels_have_variance_one_over_fan_in_and_zero_biases():
    """Brax's MLP initialisation (`kernel_init="lecun_uniform"`): every kernel, heads included,
    U(-sqrt(3 / fan_in), sqrt(3 / fan_in)), every bias 0. A Gaussian policy with a state-dependent
    std (the Brax preset's) has both heads; the value net has its own head of one output."""
    config = CONFIG.replace(kernel_init="lecun_uniform", hidden_sizes=(512, 512), state_dependent_std=True)
    family = make_family(config, Box(low=-np.ones(3), high=np.ones(3)))
    params = make_networks(config, family).init(jax.random.key(0), OBS)
    layers = {
        f"{net}/{'/'.join(str(getattr(k, 'key', k)) for k in path[:-1])}": np.asarray(leaf)
        for net in ("policy", "value")
        for path, leaf in jax.tree_util.tree_flatten_with_path(params[net])[0]
        if getattr(path[-1], "key", None) == "kernel"
    }
    assert len(layers) == 4 + 3  # policy: 2 hidden, loc, scale_raw; value: 2 hidden, head
    for name, kernel in layers.items():
        fan_in = kernel.shape[0]
        assert np.abs(kernel).max() <= np.sqrt(3.0 / fan_in), name
        # Over >= 512 draws a uniform's sample variance has a relative standard error of at most
        # sqrt(0.8 / 512) = 4%, so 15% is a wide margin; the orthogonal scheme's gains (0.01 on the
        # policy heads, sqrt 2 on hidden layers) miss 1/fan_in by far more.
        np.testing.assert_allclose(kernel.var(), 1.0 / fan_in, rtol=0.15, err_msg=name)
        assert abs(kernel.mean()) < 6.0 * np.sqrt(1.0 / fan_in / kernel.size), name
    biases = [
        np.asarray(leaf)
        for net in ("policy", "value")
        for path, leaf in jax.tree_util.tree_flatten_with_path(params[net])[0]
        if getattr(path[-1], "key", None) == "bias"
    ]
    assert len(biases) == 7 and all(np.all(b == 0.0) for b in biases)
    # The parameter tree is the orthogonal scheme's: a checkpoint's layout does not depend on it.
    orthogonal = make_networks(config.replace(kernel_init="orthogonal"), family).init(jax.random.key(0), OBS)
    assert jax.tree.structure(orthogonal) == jax.tree.structure(params)


def test_kernel_init_is_checked_and_orthogonal_by_default():
    import pytest

    from ppo_jax.core.config import KERNEL_INITS, PRESETS, ConfigError

    assert PPOConfig().kernel_init == "orthogonal" and KERNEL_INITS == ("orthogonal", "lecun_uniform")
    assert PRESETS["brax"]["kernel_init"] == "lecun_uniform" and "kernel_init" not in PRESETS["paper"]
    with pytest.raises(ConfigError, match=r"^kernel_init='he' is not known; allowed: orthogonal, lecun_uniform$"):
        PPOConfig(kernel_init="he").validate()


def test_a_network_of_several_families_starts_each_family_as_its_network_alone():
    # One torso and every family's heads: flax draws each leaf by its name, so each family's part of
    # the union (torso, heads, the Gaussian's log-std) equals its own network's initial parameters.
    from ppo_jax.core.distributions import make_families

    config = CONFIG.replace(beta_bias_init=-2.0)
    families = make_families(config, Box(low=-np.ones(3), high=np.ones(3)), ("gaussian", "beta", "discretized"))
    union = make_networks(config, families).init(jax.random.key(5), OBS)
    leaves = dict(jax.tree_util.tree_flatten_with_path(union)[0])
    seen = set()
    for family in families:
        alone = make_networks(config, family).init(jax.random.key(5), OBS)
        for path, leaf in jax.tree_util.tree_flatten_with_path(alone)[0]:
            np.testing.assert_array_equal(leaves[path], leaf, err_msg=jax.tree_util.keystr(path))
            seen.add(path)
    assert seen == set(leaves)  # and nothing else
    heads = sorted(union["policy"]["params"])
    assert heads == ["MLP_0", "alpha_raw", "beta_raw", "loc", "log_scale", "logits"]
