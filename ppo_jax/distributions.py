"""The four policy families on distrax: sample, log-prob, entropy, deterministic action, closed-form KL.

A family maps a dict of distribution parameters (what a network or a table outputs) to a distrax
distribution over the family's *sample* space, and samples to environment actions:

| family       | parameters                 | sample           | env action                          |
|--------------|----------------------------|------------------|-------------------------------------|
| gaussian     | loc, log_scale   [d]       | a in R^d         | a, clipped to the box (optional)    |
| beta         | alpha_raw, beta_raw [d]    | a in [l, r]^d    | a                                   |
| softmax      | logits [n]                 | index in 0..n-1  | index                               |
| discretized  | logits [d, bins]           | index per dim    | grid value per dim (uniform grid)   |

Beta: a = l + (r - l) x with x ~ Beta(alpha, beta), alpha = softplus(alpha_raw) + 1 (likewise beta).
Its log-prob clips x into [BETA_EPS, 1 - BETA_EPS] so that actions on the bounds stay finite.
`kl(p, q)` is KL(p || q) in closed form (distrax): summed over action dimensions.
"""

from __future__ import annotations

import dataclasses

import distrax
import jax
import jax.numpy as jnp

from envs.spaces import Box, Discrete
from ppo_jax.beta_sampling import beta_at_least_one
from ppo_jax.config import ConfigError, CONTINUOUS_POLICIES, DISCRETE_POLICIES, PPOConfig

Params = dict[str, jax.Array]

# float32 resolves 1 - 1e-6 (its spacing near 1 is 6e-8), so both clipped ends stay distinct from 0 and 1.
BETA_EPS = 1e-6


class _OnDistrax:
    """sample, log_prob and entropy straight from the family's distrax distribution (Beta adds its
    affine map to [l, r] and so has its own)."""

    def sample(self, params: Params, key: jax.Array) -> jax.Array:
        return self.distribution(params).sample(seed=key)

    def log_prob(self, params: Params, sample: jax.Array) -> jax.Array:
        return self.distribution(params).log_prob(sample)

    def entropy(self, params: Params) -> jax.Array:
        return self.distribution(params).entropy()


@dataclasses.dataclass(frozen=True)
class Gaussian(_OnDistrax):
    low: tuple[float, ...]
    high: tuple[float, ...]
    clip_actions: bool = True
    name = "gaussian"

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        d = len(self.low)
        return {"loc": (d,), "log_scale": (d,)}

    def distribution(self, params: Params) -> distrax.Distribution:
        return distrax.MultivariateNormalDiag(params["loc"], jnp.exp(params["log_scale"]))

    def env_action(self, sample: jax.Array) -> jax.Array:
        if self.clip_actions:
            return jnp.clip(sample, jnp.asarray(self.low), jnp.asarray(self.high))
        return sample

    def deterministic(self, params: Params) -> jax.Array:
        return params["loc"]


@dataclasses.dataclass(frozen=True)
class Beta:
    low: tuple[float, ...]
    high: tuple[float, ...]
    name = "beta"

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        d = len(self.low)
        return {"alpha_raw": (d,), "beta_raw": (d,)}

    def concentrations(self, params: Params) -> tuple[jax.Array, jax.Array]:
        return jax.nn.softplus(params["alpha_raw"]) + 1.0, jax.nn.softplus(params["beta_raw"]) + 1.0

    def distribution(self, params: Params) -> distrax.Distribution:
        """Over x in [0, 1]^d; `log_prob` and `entropy` below add the affine map to [l, r]."""
        alpha, beta = self.concentrations(params)
        return distrax.Independent(distrax.Beta(alpha, beta), reinterpreted_batch_ndims=1)

    @property
    def _log_width(self) -> jax.Array:
        return jnp.sum(jnp.log(jnp.asarray(self.high) - jnp.asarray(self.low)))

    def _to_unit(self, action: jax.Array) -> jax.Array:
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        return (action - low) / (high - low)

    def _from_unit(self, x: jax.Array) -> jax.Array:
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        return low + (high - low) * x

    def sample(self, params: Params, key: jax.Array) -> jax.Array:
        # Not distrax's sampler (jax.random.beta): 6-10x slower here, see ppo_jax.beta_sampling.
        alpha, beta = self.concentrations(params)
        return self._from_unit(beta_at_least_one(key, alpha, beta))

    def env_action(self, sample: jax.Array) -> jax.Array:
        return sample

    def deterministic(self, params: Params) -> jax.Array:
        alpha, beta = self.concentrations(params)
        return self._from_unit(alpha / (alpha + beta))

    def log_prob(self, params: Params, sample: jax.Array) -> jax.Array:
        x = jnp.clip(self._to_unit(sample), BETA_EPS, 1.0 - BETA_EPS)
        return self.distribution(params).log_prob(x) - self._log_width

    def entropy(self, params: Params) -> jax.Array:
        return self.distribution(params).entropy() + self._log_width


@dataclasses.dataclass(frozen=True)
class Softmax(_OnDistrax):
    n: int
    name = "softmax"

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        return {"logits": (self.n,)}

    def distribution(self, params: Params) -> distrax.Distribution:
        return distrax.Categorical(logits=params["logits"])

    def env_action(self, sample: jax.Array) -> jax.Array:
        return sample

    def deterministic(self, params: Params) -> jax.Array:
        return jnp.argmax(params["logits"], axis=-1)

    def probs(self, params: Params) -> jax.Array:
        return jax.nn.softmax(params["logits"], axis=-1)


@dataclasses.dataclass(frozen=True)
class Discretized(_OnDistrax):
    """A box turned into an independent categorical per dimension over `bins` uniform grid points."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    bins: int
    name = "discretized"

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        return {"logits": (len(self.low), self.bins)}

    @property
    def grid(self) -> jax.Array:
        """[d, bins]: bins points from low to high inclusive (31 over [-1.5, 1.5] is the paper's 0.1 step)."""
        t = jnp.linspace(0.0, 1.0, self.bins)
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        return low[:, None] + (high - low)[:, None] * t[None, :]

    def distribution(self, params: Params) -> distrax.Distribution:
        return distrax.Independent(distrax.Categorical(logits=params["logits"]), reinterpreted_batch_ndims=1)

    def env_action(self, sample: jax.Array) -> jax.Array:
        dims = jnp.arange(len(self.low))
        return self.grid[dims, sample]

    def deterministic(self, params: Params) -> jax.Array:
        return jnp.argmax(params["logits"], axis=-1)

    def probs(self, params: Params) -> jax.Array:
        return jax.nn.softmax(params["logits"], axis=-1)


Family = Gaussian | Beta | Softmax | Discretized


def sample(family: Family, params: Params, key: jax.Array) -> jax.Array:
    return family.sample(params, key)


def kl(family: Family, p: Params, q: Params) -> jax.Array:
    """KL(p || q) in closed form, summed over action dimensions (the affine map of Beta cancels)."""
    return family.distribution(p).kl_divergence(family.distribution(q))


def make_family(config: PPOConfig, action_space: Box | Discrete) -> Family:
    """The family `config.policy` for this action space; a mismatch is a ConfigError."""
    name = config.policy
    if isinstance(action_space, Discrete):
        if name not in DISCRETE_POLICIES:
            raise ConfigError(f"policy={name!r} cannot serve a discrete action space ({action_space}); "
                              f"allowed: {', '.join(DISCRETE_POLICIES)}")
        return Softmax(action_space.n)
    if name not in CONTINUOUS_POLICIES:
        raise ConfigError(f"policy={name!r} cannot serve a continuous action space ({action_space}); "
                          f"allowed: {', '.join(CONTINUOUS_POLICIES)}")
    if name == "gaussian":
        return Gaussian(action_space.low, action_space.high, config.clip_actions)
    if name == "beta":
        return Beta(action_space.low, action_space.high)
    return Discretized(action_space.low, action_space.high, config.discrete_bins)


def initial_fill(family: Family, config: PPOConfig) -> dict[str, float]:
    """Initial values of a tabular policy (the paper's bandit set-up): Gaussian N(0, 1), Beta with
    pre-softplus `beta_bias_init` (-4: alpha = beta ~ 1.018, near uniform), softmax/discretized uniform."""
    return {name: (config.beta_bias_init if name in ("alpha_raw", "beta_raw") else 0.0)
            for name in family.param_shapes()}
