"""How far a configuration's runs packed with others (ppo_jax.core.packing) are from the same runs alone.

    python -m experiments.benchmarks.packed_rounding [--iterations K]
    XLA_FLAGS=--xla_cpu_max_isa=AVX2 python -m experiments.benchmarks.packed_rounding   # another CPU's code

On the set-ups of tests/test_packing.py (bandits, 2 seeds, 256 samples per iteration), prints per
packing the largest absolute difference over every metric, iteration and final-state leaf between
each configuration's share of the packed program and run_seeds of it alone (and where it is), and
the largest share of the tolerances tests/test_packing.py asserts that any difference uses (at
iteration 1, and over everything; 1.000 is the limit). A packed program is another program than
the lone one, so XLA may round it otherwise (docs/design.md, "Determinism and what is
bit-identical"); the tests' tolerances must hold these with a margin, under every instruction set
XLA may compile for.
"""

from __future__ import annotations

import argparse
import os

SEEDS = [0, 1]
# tests/test_packing.py's tolerances (rtol, atol): at iteration 1, and over all iterations and the state.
FIRST = (1e-6, 1e-7)
ALL = (1e-5, 1e-6)


def setups(iterations: int | None = None) -> dict:
    """name -> (env, the configurations packed together), as tests/test_packing.py packs them (4
    iterations of the discrete bandit, 3 of single-peak, or `iterations`)."""
    import envs  # deferred: as in main, this script loads JAX only once it runs

    discrete_env = envs.make("discrete-bandit", num_actions=10)
    discrete = (
        envs.get_spec("discrete-bandit").default_config().replace(iterations=iterations or 4, epochs=2, batch_size=256)
    )
    peak = envs.make("single-peak")

    def continuous(policy):
        return (
            envs.get_spec("single-peak")
            .default_config()
            .replace(policy=policy, iterations=iterations or 3, epochs=2, batch_size=256, minibatches=4)
        )

    scaling = dict(objective="kl-reverse", normalize_advantages=False)
    objectives = ("clip", "kl-forward", "kl-reverse")
    return {
        "discrete: three objectives": (discrete_env, [discrete.replace(objective=o) for o in objectives]),
        "gaussian: three objectives": (peak, [continuous("gaussian").replace(objective=o) for o in objectives]),
        "beta: clip, kl-reverse": (peak, [continuous("beta").replace(objective=o) for o in ("clip", "kl-reverse")]),
        "discrete: lr, clip_eps, kl_beta": (
            discrete_env,
            [
                discrete,
                discrete.replace(lr=0.03, clip_eps=0.05),
                discrete.replace(objective="kl-forward", kl_beta=0.3),
                discrete.replace(objective="kl-forward"),
            ],
        ),
        "discrete: two lr only": (discrete_env, [discrete, discrete.replace(lr=0.03)]),
        "discrete: reward scalings, normalisation": (
            discrete_env,
            [
                discrete.replace(**dict(scaling, reward_scaling="none")),
                discrete.replace(**dict(scaling, reward_scaling="constant", reward_scale=10.0)),
                discrete.replace(**dict(scaling, reward_scaling="return-std")),
                discrete.replace(**dict(scaling, reward_scaling="none", normalize_advantages=True)),
            ],
        ),
    }


def largest_differences(packed, alone) -> dict:
    """Between two RunResults of the same configuration and seeds: the largest absolute difference
    of a float (and where), and the largest share of tests/test_packing.py's tolerances that a
    difference uses, |packed - alone| / (atol + rtol |alone|): at iteration 1 (FIRST) and over every
    iteration and final-state leaf (ALL); 1 is the tolerance's limit. Integers must be equal (inf)."""
    import jax  # deferred: as in main
    import numpy as np

    def raw(x):
        return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x

    pairs = [(k, np.asarray(packed.metrics[k]), np.asarray(alone.metrics[k]), True) for k in alone.metrics]
    leaves_p = jax.tree_util.tree_leaves_with_path(jax.tree_util.tree_map(raw, packed.state))
    leaves_a = jax.tree_util.tree_leaves(jax.tree_util.tree_map(raw, alone.state))
    for (path, p), a in zip(leaves_p, leaves_a, strict=True):
        pairs.append((f"state{jax.tree_util.keystr(path)}", np.asarray(p), np.asarray(a), False))
    out = {"abs": 0.0, "where": "-", "first": 0.0, "all": 0.0}
    for name, p, a, per_iteration in pairs:
        if not np.issubdtype(a.dtype, np.inexact):
            if not np.array_equal(p, a):
                out.update({"abs": float("inf"), "where": name, "first": float("inf"), "all": float("inf")})
            continue
        p, a = p.astype(np.float64), a.astype(np.float64)
        diff = np.where(np.isnan(p) & np.isnan(a), 0.0, np.abs(p - a))
        if diff.size and diff.max() > out["abs"]:
            i = np.unravel_index(np.argmax(diff), diff.shape)
            out["abs"], out["where"] = float(diff[i]), f"{name} @ it {i[1] + 1}" if per_iteration else name
        out["all"] = max(out["all"], float(np.max(diff / (ALL[1] + ALL[0] * np.abs(a)), initial=0.0)))
        if per_iteration:
            first = diff[:, :1] / (FIRST[1] + FIRST[0] * np.abs(a[:, :1]))
            out["first"] = max(out["first"], float(np.max(first, initial=0.0)))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, help="iterations per run (default: the tests', 3 or 4)")
    args = parser.parse_args(argv)

    # deferred: the arguments are checked (and --help printed) before JAX, seconds to import, is loaded
    import jax

    from ppo_jax.run.packed import run_packed
    from ppo_jax.run.runner import run_seeds

    isa = next((f for f in os.environ.get("XLA_FLAGS", "").split() if "max_isa" in f), "the host's default ISA")
    length = f"{args.iterations} iterations" if args.iterations else "the tests' iterations"
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}, {isa}, {length}, seeds {SEEDS}")
    print(f"{'packed':<42} {'max |packed - alone|':>20}  {'where':<34} {'of tol. @ 1':>11}  {'of tol.':>7}")
    for name, (env, configs) in setups(args.iterations).items():
        results = run_packed(configs, env, [SEEDS] * len(configs))
        rows = [largest_differences(r, run_seeds(r.config, env, SEEDS)) for r in results]
        worst = max(rows, key=lambda r: r["abs"])
        first, every = max(r["first"] for r in rows), max(r["all"] for r in rows)
        print(f"{name:<42} {worst['abs']:>20.3g}  {worst['where']:<34} {first:>11.3f}  {every:>7.3f}", flush=True)


if __name__ == "__main__":
    main()
