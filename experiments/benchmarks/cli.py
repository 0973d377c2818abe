"""Wall time of a whole `ppo-jax train` command: cold (no compilation cache), first (cache empty), warm (cache filled).

    python -m experiments.benchmarks.cli [--repeats 3] [-- ARGS for ppo-jax train]

Default ARGS: the quick start's job (discrete-bandit, the three objectives, 20 seeds). Each
measurement is a fresh process, so it includes Python and JAX start-up, tracing, compilation (cold)
or cache loads (warm), the runs and the files; it prints the median and all repeats, and the
steps/s and compile seconds that the runs themselves report.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT = ["discrete-bandit", "--objective", "all", "--seeds", "20"]


def timed_run(args: list[str], cache: str, out: Path) -> float:
    env = dict(os.environ, PPO_JAX_CACHE=cache)
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "ppo_jax.cli.main", "train", *args, "--out", str(out), "--no-progress"],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return time.perf_counter() - start


def read_summaries(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(out.glob("**/summary.json"))]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else DEFAULT
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    opts = parser.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    with tempfile.TemporaryDirectory() as tmp:
        out, cache = Path(tmp) / "run", str(Path(tmp) / "cache")
        cold = [timed_run(extra, "0", out) for _ in range(opts.repeats)]
        reported_cold = read_summaries(out)
        # A user's very first run: the cache is on but empty (identical programs, such as one
        # init shared by several objectives, are then compiled once).
        first = [timed_run(extra, str(Path(tmp) / f"empty{i}"), out) for i in range(opts.repeats)]
        timed_run(extra, cache, out)  # fills the cache
        warm = [timed_run(extra, cache, out) for _ in range(opts.repeats)]
        reported_warm = read_summaries(out)
    print(f"ppo-jax train {' '.join(extra)}")
    print(f"  cold (no cache): median {statistics.median(cold):.1f} s  runs {[round(t, 1) for t in cold]}")
    print(f"  first (empty cache): median {statistics.median(first):.1f} s  runs {[round(t, 1) for t in first]}")
    print(f"  warm (cache):    median {statistics.median(warm):.1f} s  runs {[round(t, 1) for t in warm]}")
    for c, w in zip(reported_cold, reported_warm):
        print(
            f"  {c['objective']}/{c['policy']}: {c['steps_per_second']:,.0f} steps/s, "
            f"compile {c['compile_seconds']:.1f} s (last cold run); "
            f"{w['steps_per_second']:,.0f} steps/s, compile {w['compile_seconds']:.1f} s (last warm run); "
            f"{c['device']}, jax {c['jax_version']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
