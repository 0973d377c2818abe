"""The notebooks run top to bottom in their quick mode (PPO_JAX_QUICK=1); a failing cell fails the test.

mjx_training's quick mode is the suite's one MJX run: `ppo-jax experiment beta-vs-gaussian
--quick` (a tiny inverted pendulum, both policies); its results are then checked and redrawn.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def execute(name: str, out: Path) -> None:
    notebook = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    saved = {k: os.environ.get(k) for k in ("PPO_JAX_QUICK", "PPO_JAX_NOTEBOOK_OUT")}
    os.environ.update(PPO_JAX_QUICK="1", PPO_JAX_NOTEBOOK_OUT=str(out))
    try:
        NotebookClient(notebook, timeout=600, kernel_name="python3",
                       resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.mark.parametrize("name", ["failure_modes", "throughput"])
def test_notebook_runs(name, tmp_path):
    execute(name, tmp_path)


def test_mjx_training_notebook_trains_beta_and_gaussian(tmp_path):
    execute("mjx_training", tmp_path)
    out = tmp_path / "mjx_training"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["experiment"] == "beta-vs-gaussian"
    assert [c["name"] for c in summary["configurations"]] == ["inverted-pendulum_beta", "inverted-pendulum_gaussian"]
    for c in summary["configurations"]:
        returns = np.load(out / "metrics" / f"{c['name']}.npz")["episode_return"]
        assert returns.shape == (2, 3) and np.all(np.isfinite(returns)) and np.all(returns > 0)
    # Run without figures (as on the GPU machine); drawn afterwards from the folder.
    assert not (out / "beta_vs_gaussian.png").exists()
    from ppo_jax import cli_experiment

    assert cli_experiment.main(["--replot", str(out)]) == 0
    assert (out / "beta_vs_gaussian.png").exists() and "inverted-pendulum: final return" in (out / "report.md").read_text()
