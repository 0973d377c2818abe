"""The per-epoch shuffle timed: jax.random.permutation against ppo_jax.core.shuffle.permutation.

    python -m experiments.benchmarks.shuffle [--runs 60] [--sizes 32 512 2048] [--epochs 100] [--repeats 7]

Each program draws `--epochs` permutations of each size for `--runs` vmapped runs, as the trainer's
epochs do, inside one lax.scan. Both are compiled ahead of time and called once as a warm-up; the
command prints the median of the timed calls and checks that both give the same integers (every
run's whole permutation).
"""

from __future__ import annotations

import argparse
import statistics
import time


def count(text: str) -> int:
    """An argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is invalid; allowed: an integer >= 1")
    return value


def main(argv: list[str] | None = None) -> list[dict]:
    """Prints the table; returns its rows as measured (size, both medians in seconds, same), so
    that a caller reads the timings themselves rather than their printed digits (a fast size
    prints 0.0 ms)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=count, default=60, help="vmapped runs (the bandit experiments' packed 3 x 20)")
    parser.add_argument("--sizes", type=count, nargs="+", default=[32, 512, 2048], help="elements per permutation")
    parser.add_argument("--epochs", type=count, default=100, help="permutations per run in one call")
    parser.add_argument("--repeats", type=count, default=7, help="timed calls after the warm-up")
    args = parser.parse_args(argv)

    # deferred: the arguments are checked (and --help printed) before JAX, seconds to import, is loaded
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ppo_jax.core.shuffle import permutation

    print(jax.devices()[0].device_kind, "jax", jax.__version__, flush=True)
    keys = jax.random.split(jax.random.key(0), args.runs)

    def program(shuffle, n):
        def epochs(keys):
            def epoch(_, i):
                orders = jax.vmap(lambda k: shuffle(jax.random.fold_in(k, i), n))(keys)
                return None, orders[:, 0]  # one element each keeps the whole sort in the program

            return jax.lax.scan(epoch, None, jnp.arange(args.epochs))[1]

        return jax.jit(epochs).lower(keys).compile()

    print(f"{'size':>6}  {'jax.random.permutation':>22}  {'shuffle.permutation':>20}  speed-up  same")
    rows = []
    for n in args.sizes:
        medians = []
        for shuffle in (jax.random.permutation, permutation):
            compiled = program(shuffle, n)
            compiled(keys)  # the warm-up
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                jax.block_until_ready(compiled(keys))
                times.append(time.perf_counter() - start)
            medians.append(statistics.median(times))
        same = np.array_equal(
            jax.vmap(lambda k: jax.random.permutation(k, n))(keys), jax.jit(jax.vmap(lambda k: permutation(k, n)))(keys)
        )
        ours, theirs = 1e3 * medians[1], 1e3 * medians[0]
        print(f"{n:>6}  {theirs:>19.1f} ms  {ours:>17.1f} ms  {theirs / ours:>7.2f}x  {same}")
        rows.append({"size": n, "jax_seconds": medians[0], "ours_seconds": medians[1], "same": bool(same)})
    return rows


if __name__ == "__main__":
    main()
