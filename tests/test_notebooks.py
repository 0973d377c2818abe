"""The committed notebooks: saved with the outputs of a run (so that a code host shows their figures), with
the cells notebooks/build.py writes, and still running top to bottom in their quick mode (PPO_JAX_QUICK=1);
a failing cell fails the test.

mjx_training (`ppo-jax experiment beta-vs-gaussian --quick`: a tiny inverted pendulum, both
policies) is run and checked in tests/test_mjx.py, beside the fixture that compiles its Beta program.
"""

from __future__ import annotations

import re

import nbformat
import pytest
from run_notebook import BUILD, execute, path_of

SAVED = "**Saved outputs.**"


def _outputs(notebook):
    return [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs]


def _has_figure(notebook) -> bool:
    return any("image/png" in o.get("data", {}) for o in _outputs(notebook))


@pytest.mark.parametrize("name", sorted(BUILD.NOTEBOOKS))
def test_committed_notebook_is_saved_with_the_outputs_of_a_run(name):
    path = path_of(name)
    committed = nbformat.read(path, as_version=4)
    built = BUILD.notebook(BUILD.NOTEBOOKS[name])
    # The cells build.py writes: a notebook edited by hand, or build.py edited without a rebuild, fails.
    assert [(c.cell_type, c.source) for c in committed.cells[1:]] == [(c.cell_type, c.source) for c in built.cells[1:]]
    about, _, saved = committed.cells[0].source.partition(SAVED)
    assert about == built.cells[0].source.partition(SAVED)[0]
    # The note says which run produced the outputs, as --execute writes it (not the unexecuted placeholder).
    note = r"on \d{4}-\d\d-\d\d, on .*jax \d+(\.\d+)+: the (full|quick) budget.*\. It took \d+ s"
    assert re.search(note, saved), saved
    code = [c for c in committed.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))  # one run, top to bottom
    assert not [o for o in _outputs(committed) if o.output_type == "error"]
    assert _has_figure(committed)
    assert not [c.source for c in committed.cells if "sys.path" in c.source]  # the package is installed
    assert path.stat().st_size < 1 << 20


@pytest.mark.slow
@pytest.mark.parametrize("name", ["failure_modes", "throughput"])
def test_notebook_runs(name, tmp_path):
    committed = path_of(name).read_bytes()
    executed = execute(name, tmp_path)
    assert _has_figure(executed)
    assert path_of(name).read_bytes() == committed
