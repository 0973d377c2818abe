"""`execute(name, out)`: runs notebooks/NAME.ipynb top to bottom in its quick mode (PPO_JAX_QUICK=1,
output under `out`); a failing cell raises."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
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
