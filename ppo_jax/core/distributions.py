"""The four policy families on distrax: sample, log-prob, entropy, deterministic action, closed-form KL.

A family maps a dict of distribution parameters (what a network or a table outputs) to a distrax
distribution over the family's *sample* space, and samples to environment actions:

| family       | parameters                     | sample           | env action                               |
|--------------|--------------------------------|------------------|------------------------------------------|
| gaussian     | loc, log_scale/scale_raw [d]   | u in R^d         | u clipped to the box (optional), or f(u) |
| beta         | alpha_raw, beta_raw [d]        | a in [l, r]^d    | a                                        |
| softmax      | logits [n]                     | index in 0..n-1  | index                                    |
| discretized  | logits [d, bins]               | index per dim    | grid value per dim (uniform grid)        |

Gaussian: std = exp(log_scale), or softplus(scale_raw) + 1e-3 (Brax's); with `tanh_squash` the env
action is a = f(u) = l + (r - l) (tanh(u) + 1) / 2, and log-prob and entropy are those of a (the
density of u less log|da/du|), while the sample, and so the PPO ratio and the KL, stay in u.
Beta: a = l + (r - l) x with x ~ Beta(alpha, beta), alpha = softplus(alpha_raw) + 1 (likewise beta).
Its log-prob clips x into [BETA_EPS, 1 - BETA_EPS] so that actions on the bounds stay finite.
`kl(p, q)` is KL(p || q) in closed form (distrax): summed over action dimensions. `FAMILIES` maps
each of ppo_jax.core.config.POLICIES to its class (checked at import: every name has one), whose
`make(config, action_space)` builds it; `make_family` picks the config's.

A program whose runs use several families (ppo_jax.core.packing) acts through `Chosen`: the union of
their parameters (the names are disjoint), every family's own sample, and each value the run's
family's, selected by the run's code (`Hyperparams.policy`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import distrax
import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.core.beta_sampling import beta_at_least_one
from ppo_jax.core.config import CONTINUOUS_POLICIES, DISCRETE_POLICIES, POLICIES, ConfigError, PPOConfig, is_choice
from ppo_jax.core.spaces import Box, Discrete

Params = dict[str, jax.Array]

# float32 resolves 1 - 1e-6 (its spacing near 1 is 6e-8), so both clipped ends stay distinct from 0 and 1.
BETA_EPS = 1e-6

# Brax's floor under a softplus std: the policy can never become deterministic.
SOFTPLUS_MIN_SCALE = 1e-3

# Gauss-Hermite rule (probabilists' weight exp(-x^2/2), weights normalised to sum to 1) for
# E_{u ~ N(loc, s^2)}[log(1 - tanh(u)^2)] in the squashed entropy. The integrand bends sharply at
# u = 0 on the scale of a wide std, so the error grows with it; against adaptive quadrature
# (float64, per action dimension, worst over loc in [-3, 3]) it is, with 64 nodes: 1e-15 nats at
# std 0.69 (the Brax preset's start), 3e-11 at 1, 6e-8 at 1.5, 3e-6 at 2, 3e-5 at 2.5, 2e-4 at 3,
# 4e-3 at 5 (32 nodes: 2e-4 at std 2; 16: 5e-4 at 1.5). In float32 rounding adds ~1e-6. It costs
# [batch, d, 64] elementwise ops per entropy, small beside the policy network.
_nodes, _weights = np.polynomial.hermite_e.hermegauss(64)
GH_NODES, GH_WEIGHTS = _nodes.astype(np.float32), (_weights / np.sqrt(2.0 * np.pi)).astype(np.float32)


def _log_sech2(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2) as 2 (log 2 - u - softplus(-2u)): finite where tanh(u)^2 rounds to 1."""
    return 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))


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
    """A diagonal Gaussian over u; with `tanh_squash` the env action is a = f(u), the affine tanh map
    into the box, and `log_prob`/`entropy` are of a's density (the sample stays u, so the PPO ratio
    and `kl` are unchanged: f is a bijection, under which the log-Jacobian cancels in a ratio and KL
    is invariant, so the closed-form KL of the two Normals in u is exact)."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    clip_actions: bool = True  # moot when tanh_squash
    tanh_squash: bool = False
    scale: str = "exp"  # one of config.GAUSSIAN_SCALES
    name = "gaussian"

    @classmethod
    def make(cls, config: PPOConfig, space: Box) -> Gaussian:
        return cls(space.low, space.high, config.clip_actions, config.tanh_squash, config.gaussian_scale)

    @property
    def scale_param(self) -> str:
        """The name of the parameter that `stddev` maps to the std."""
        return "scale_raw" if self.scale == "softplus" else "log_scale"

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        d = len(self.low)
        return {"loc": (d,), self.scale_param: (d,)}

    def stddev(self, params: Params) -> jax.Array:
        raw = params[self.scale_param]
        if self.scale == "softplus":
            return jax.nn.softplus(raw) + SOFTPLUS_MIN_SCALE
        return jnp.exp(raw)

    def distribution(self, params: Params) -> distrax.Distribution:
        """Over the pre-squash sample u (what `sample` draws and `log_prob` takes)."""
        return distrax.MultivariateNormalDiag(params["loc"], self.stddev(params))

    @property
    def _log_half_width(self) -> jax.Array:
        """[d]: log((r - l) / 2), with log(1 - tanh(u)^2) the log|da/du| of the squash a = f(u)."""
        return jnp.log((jnp.asarray(self.high) - jnp.asarray(self.low)) / 2.0)

    def env_action(self, sample: jax.Array) -> jax.Array:
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        if self.tanh_squash:
            return low + (high - low) * (jnp.tanh(sample) + 1.0) / 2.0
        if self.clip_actions:
            return jnp.clip(sample, low, high)
        return sample

    def deterministic(self, params: Params) -> jax.Array:
        # Squashed, env_action makes this f(loc): the median of a (f is monotone), Brax's choice too.
        return params["loc"]

    def log_prob(self, params: Params, sample: jax.Array) -> jax.Array:
        log_p = self.distribution(params).log_prob(sample)
        if self.tanh_squash:
            log_p = log_p - jnp.sum(self._log_half_width + _log_sech2(sample), axis=-1)
        return log_p

    def entropy(self, params: Params) -> jax.Array:
        # H(a) = H(u) + E[sum_d log|da/du|]. distrax's Transformed distribution has no closed-form
        # entropy for a tanh bijector, and a sampled estimate would need a key and add noise; the
        # Gauss-Hermite sum is deterministic and differentiable in loc and std.
        entropy = self.distribution(params).entropy()
        if not self.tanh_squash:
            return entropy
        loc, std = params["loc"], self.stddev(params)
        u = loc[..., None] + std[..., None] * jnp.asarray(GH_NODES)  # [..., d, nodes]
        # A sum, not `@`: a GPU may run a float32 matmul in TF32.
        expected_log_sech2 = jnp.sum(_log_sech2(u) * jnp.asarray(GH_WEIGHTS), axis=-1)  # [..., d]
        return entropy + jnp.sum(self._log_half_width + expected_log_sech2, axis=-1)


@dataclasses.dataclass(frozen=True)
class Beta:
    low: tuple[float, ...]
    high: tuple[float, ...]
    name = "beta"

    @classmethod
    def make(cls, config: PPOConfig, space: Box) -> Beta:
        del config
        return cls(space.low, space.high)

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
        # Not distrax's sampler (jax.random.beta): its per-element rejection loop is slow on a CPU
        # and a host sync per step on a GPU; see ppo_jax.core.beta_sampling.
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

    @classmethod
    def make(cls, config: PPOConfig, space: Discrete) -> Softmax:
        del config
        return cls(space.n)

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        return {"logits": (self.n,)}

    def distribution(self, params: Params) -> distrax.Distribution:
        return distrax.Categorical(logits=params["logits"])

    def sample(self, params: Params, key: jax.Array) -> jax.Array:
        # jax.random.categorical with the arms as the leading axis: its Gumbel noise is drawn
        # arm-major ([n, *batch]), so arm j's noise for sample i sits at the same place of the
        # stream whatever n is, and a k-arm bandit padded to n arms (the rest masked,
        # envs.bandits.DiscreteBandit.padded_task) draws the very actions the k-arm bandit draws
        # alone. distrax's sample draws it sample-major ([*batch, n]), where it moves with n.
        return jax.random.categorical(key, jnp.moveaxis(params["logits"], -1, 0), axis=0)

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

    @classmethod
    def make(cls, config: PPOConfig, space: Box) -> Discretized:
        return cls(space.low, space.high, config.discrete_bins)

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

_BY_NAME = {cls.name: cls for cls in (Gaussian, Beta, Softmax, Discretized)}
if set(_BY_NAME) != set(POLICIES):
    raise ImportError(f"the families ({', '.join(_BY_NAME)}) are not the policies ({', '.join(POLICIES)})")
# Each of ppo_jax.core.config.POLICIES to its family's class (`make(config, action_space)` builds one).
FAMILIES: dict[str, type[Family]] = {name: _BY_NAME[name] for name in POLICIES}


@dataclasses.dataclass(frozen=True)
class Chosen:
    """The family that `code` names (a run's `Hyperparams.policy`, its policy's `choice_index`) among
    `families`, in a program whose runs use several.

    Its parameters are the union of the families' (`union_shapes`); its sample is every family's
    own, by family name, each drawn with the key that family alone draws with. Each method computes
    every family's value and selects the run's, so a run gets what its family alone gives, and the
    values not selected get zero cotangents: the other families' parameters get zero gradients."""

    families: tuple[Family, ...]
    code: jax.Array

    def select(self, values: Sequence[Any]) -> Any:
        """The run's family's of `values` (one pytree per family, of one structure)."""
        chosen = [is_choice(self.code, "policy", f.name) for f in self.families[:-1]]
        return jax.tree_util.tree_map(lambda *v: jnp.select(chosen, v[:-1], v[-1]), *values)

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        return union_shapes(self.families)

    def sample(self, params: Params, key: jax.Array) -> dict[str, jax.Array]:
        return {f.name: f.sample(params, key) for f in self.families}

    def deterministic(self, params: Params) -> dict[str, jax.Array]:
        return {f.name: f.deterministic(params) for f in self.families}

    def env_action(self, sample: dict[str, jax.Array]) -> jax.Array:
        return self.select([f.env_action(sample[f.name]) for f in self.families])

    def log_prob(self, params: Params, sample: dict[str, jax.Array]) -> jax.Array:
        return self.select([f.log_prob(params, sample[f.name]) for f in self.families])

    def entropy(self, params: Params) -> jax.Array:
        return self.select([f.entropy(params) for f in self.families])

    def kl(self, p: Params, q: Params) -> jax.Array:
        return self.select([kl(f, p, q) for f in self.families])


def chosen(families: tuple[Family, ...], code: jax.Array | None) -> Family | Chosen:
    """A run's family in a program of `families`: the one family, fixed at trace time, or the
    `Chosen` one of several by the run's `code` (ValueError without one)."""
    if len(families) == 1:
        return families[0]
    if code is None:
        raise ValueError(f"a program of several families ({', '.join(f.name for f in families)}) needs each run's code")
    return Chosen(families, code)


def union_shapes(families: Sequence[Family]) -> dict[str, tuple[int, ...]]:
    """Every family's parameter shapes in one dict, in the families' order (their names are disjoint)."""
    return {name: shape for f in families for name, shape in f.param_shapes().items()}


def sample(family: Family | Chosen, params: Params, key: jax.Array) -> Any:
    return family.sample(params, key)


def kl(family: Family | Chosen, p: Params, q: Params) -> jax.Array:
    """KL(p || q) in closed form, summed over action dimensions (the affine map of Beta cancels)."""
    if isinstance(family, Chosen):
        return family.kl(p, q)
    return family.distribution(p).kl_divergence(family.distribution(q))


def make_family(config: PPOConfig, action_space: Box | Discrete) -> Family:
    """The family `config.policy` for this action space; a mismatch is a ConfigError."""
    name = config.policy
    if isinstance(action_space, Discrete):
        if name not in DISCRETE_POLICIES:
            raise ConfigError(
                f"policy={name!r} cannot serve a discrete action space ({action_space}); "
                f"allowed: {', '.join(DISCRETE_POLICIES)}"
            )
    elif name not in CONTINUOUS_POLICIES:
        raise ConfigError(
            f"policy={name!r} cannot serve a continuous action space ({action_space}); "
            f"allowed: {', '.join(CONTINUOUS_POLICIES)}"
        )
    return FAMILIES[name].make(config, action_space)


def make_families(
    config: PPOConfig, action_space: Box | Discrete, policies: Sequence[str] | None = None
) -> tuple[Family, ...]:
    """The families `policies` name (default: the config's own), each as `config` with that policy
    makes it for this action space."""
    return tuple(make_family(config.replace(policy=p), action_space) for p in policies or (config.policy,))


def initial_fill(family: Family, config: PPOConfig) -> dict[str, float]:
    """Initial values of a tabular policy (the paper's bandit set-up): Gaussian N(0, 1) (std 0.694
    with the softplus scale, whose raw parameter is also 0), Beta with
    pre-softplus `beta_bias_init` (-4: alpha = beta ~ 1.018, near uniform), softmax/discretized uniform."""
    return {
        name: (config.beta_bias_init if name in ("alpha_raw", "beta_raw") else 0.0) for name in family.param_shapes()
    }
