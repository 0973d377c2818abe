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

from envs.spaces import Box
from ppo_jax import PPOConfig
from ppo_jax.core.distributions import make_family
from ppo_jax.core.networks import init_one_at_a_time, make_networks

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
