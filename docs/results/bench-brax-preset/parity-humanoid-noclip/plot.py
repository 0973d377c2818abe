"""Eval return against env steps on Humanoid: Brax's three seeds (parity-humanoid/bench.json, an
H200 call) and our 8 vmapped seeds under the preset without the observation clip (this folder's
bench.json, an H100 call). Learning curves only: the two calls ran on different cards, so their
speeds are not compared here. Also prints, per evaluation, two tests of our seeds against Brax's.
From the repository root:
python docs/results/bench-brax-preset/parity-humanoid-noclip/plot.py"""

import json
from pathlib import Path

from ppo_jax.run.bench import plot_eval_curves

here = Path(__file__).parent
brax = [
    r
    for r in json.loads((here.parent / "parity-humanoid" / "bench.json").read_text())["results"]
    if "brax" in r["what"].lower()
]
ours = [r for r in json.loads((here / "bench.json").read_text())["results"] if r["what"] == "ppo-jax trainer"]
plot_eval_curves(brax + ours, here / "eval_curves.png", title="humanoid, Brax preset, 10.5M steps")

# Our 8 seeds against Brax's 3 at each evaluation: exact Mann-Whitney and Welch's t-test, two-sided.
if __name__ == "__main__":
    from scipy.stats import mannwhitneyu, ttest_ind

    for k, step in enumerate(ours[0]["eval_steps"]):
        mine = ours[0]["eval_returns"][k]
        theirs = [run["eval_returns"][run["eval_steps"].index(step)] for run in brax]
        print(
            f"{step:>10,}  Mann-Whitney p = {mannwhitneyu(mine, theirs, method='exact').pvalue:.3f}"
            f"  Welch p = {ttest_ind(mine, theirs, equal_var=False).pvalue:.3f}"
        )
