"""`execute(name, out)`: runs the committed notebooks/NAME.ipynb top to bottom in its quick mode
(PPO_JAX_QUICK=1; results under `out`, also the kernel's working folder) and returns the executed
notebook. It runs a copy in memory, so the committed file (saved with the outputs of a full run) is
never rewritten by a test. A failing cell raises nbclient's CellExecutionError.

The notebooks are executed by notebooks/build.py's `execute`, the same code that saved their
outputs; `BUILD` is that module (notebooks/ is a folder of files, not a package).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]


def _load_build():
    spec = importlib.util.spec_from_file_location("notebooks_build", ROOT / "notebooks" / "build.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolves the module of the classes it processes
    spec.loader.exec_module(module)
    return module


BUILD = _load_build()


def path_of(name: str) -> Path:
    return ROOT / "notebooks" / f"{name}.ipynb"


def execute(name: str, out: Path) -> nbformat.NotebookNode:
    notebook = nbformat.read(path_of(name), as_version=4)
    for cell in notebook.cells:  # the returned outputs are this run's only, whatever the file holds
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    BUILD.execute(notebook, quick=True, out=out, cwd=out)
    return notebook
