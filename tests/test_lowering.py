"""ppo_jax.run.lowering: clean lowering starts from empty trace caches, one lowering at a time, and
changes no result."""

import gc
import subprocess
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs.registry import make
from ppo_jax.core.config import PPOConfig
from ppo_jax.run.lowering import Compiler, clean_traces
from ppo_jax.run.options import RunOptions
from ppo_jax.run.runner import run_seeds


def test_clean_traces_empties_the_trace_cache_and_pauses_the_collector():
    program = jax.jit(lambda x: jnp.sin(x) * 2)
    x = jnp.ones(3)
    first = program.trace(x).jaxpr.jaxpr
    assert program.trace(x).jaxpr.jaxpr is first  # cached: a later program would share its lowering
    with clean_traces():
        assert not gc.isenabled()
        assert program.trace(x).jaxpr.jaxpr is not first
    assert gc.isenabled()


def test_clean_lowerings_of_one_process_take_turns():
    spans = []

    def lower() -> None:
        with clean_traces():
            begin = time.perf_counter()
            time.sleep(0.2)
            spans.append((begin, time.perf_counter()))

    threads = [threading.Thread(target=lower) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    spans.sort()
    assert len(spans) == 3
    assert all(later[0] >= earlier[1] for earlier, later in zip(spans, spans[1:]))


def test_compiler_compiles_the_same_program_either_way():
    program = jax.jit(lambda x: jnp.cumsum(x) ** 2)
    x = jnp.arange(5.0)
    np.testing.assert_array_equal(Compiler(clean=True)("p", program, x)(x), Compiler()("p", program, x)(x))


def test_a_run_lowered_clean_equals_the_run_lowered_as_usual():
    config = PPOConfig(iterations=3, num_envs=16, batch_size=64, minibatches=2, epochs=2, lr=0.1)
    env = make("single-peak")
    usual = run_seeds(config, env, [0, 1])
    clean = run_seeds(config, env, [0, 1], options=RunOptions(clean_lowering=True))
    assert clean.metrics.keys() == usual.metrics.keys()
    for name, values in usual.metrics.items():
        np.testing.assert_array_equal(clean.metrics[name], values, err_msg=name)


# Loading runs in a fresh interpreter: on a CPU an executable loaded into a process that has
# compiled a similar program fails when called (ppo_jax.run.lowering), so `load=True` there is for
# a process that compiled nothing like it, as a GPU run's loads need no such care.
LOAD_CHECK = """
import sys
from pathlib import Path
import jax, jax.numpy as jnp, numpy as np
from ppo_jax.run.lowering import Compiler
folder, step = Path(sys.argv[1]), sys.argv[2]


# Static data that compares by value and prints as its address (another in each process), as MJX's
# array wrappers do: a program is found by its arguments' tree, not by the tree's text.
class Aux:
    def __init__(self, value):
        self.value = value

    def __eq__(self, other):
        return isinstance(other, Aux) and other.value == self.value

    def __hash__(self):
        return hash(self.value)


@jax.tree_util.register_pytree_node_class
class Box:
    def __init__(self, x, aux):
        self.x, self.aux = x, aux

    def tree_flatten(self):
        return (self.x,), self.aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(children[0], aux)


program = jax.jit(lambda box: jnp.cumsum(box.x) * 3 * box.aux.value)
x = Box(jnp.arange(4.0), Aux(1))
if step == "save":
    Compiler(executables=folder, save=True)("p", program, x)
    default = Compiler(executables=folder)
    default("p", program, x)
    assert default.loaded == [], default.loaded  # a CPU does not load by default
elif step == "load":
    loading = Compiler(executables=folder, load=True)
    np.testing.assert_array_equal(loading("p", program, x)(x), np.cumsum(np.arange(4.0)) * 3)
    assert loading.loaded == ["p"], loading.loaded
    other = Compiler(executables=folder, load=True)
    y = Box(jnp.arange(5.0), Aux(1))
    np.testing.assert_array_equal(other("p", program, y)(y), np.cumsum(np.arange(5.0)) * 3)
    assert other.loaded == [], other.loaded  # another shape: compiled here
    (folder / "p.xla").write_bytes(b"not a program")
    broken = Compiler(executables=folder, load=True)
    np.testing.assert_array_equal(broken("p", program, x)(x), np.cumsum(np.arange(4.0)) * 3)
    assert broken.loaded == [], broken.loaded
print("ok")
"""


def test_a_saved_program_loads_only_for_the_arguments_it_was_compiled_for(tmp_path):
    for step in ("save", "load"):
        done = subprocess.run(
            [sys.executable, "-c", LOAD_CHECK, str(tmp_path), step], capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0 and done.stdout.strip() == "ok", done.stdout + done.stderr
    assert Compiler().load is None and not Compiler(executables=tmp_path).loaded
