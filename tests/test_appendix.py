"""`ppo-jax experiment mujoco-appendix --quick` on the CPU: killed after its first program, rerun into
the same folder, it keeps that program's results as they were and runs only the other; the report
then holds every comparison, the per-task table, the cross-task aggregates and the programs' times."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def _command(out):
    return [
        sys.executable,
        "-m",
        "ppo_jax.cli.experiment",
        "mujoco-appendix",
        "--quick",
        "--seeds",
        "2",
        "--no-figures",
        "--out",
        str(out),
    ]


def test_the_appendix_resumes_after_a_kill_without_redoing_a_finished_program(tmp_path):
    out = tmp_path / "appendix"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    first = subprocess.Popen(_command(out), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines = []
    for line in first.stdout:
        lines.append(line)
        if line.strip().startswith("[1/2]") and "results saved in" in line:
            first.kill()  # SIGKILL: no handler runs, whatever was in flight is lost
            break
    first.wait(timeout=60)
    assert first.returncode == -9, "".join(lines)
    sweep = json.loads((out / "sweep.json").read_text())
    kept = sorted(c["name"] for c in sweep["configurations"])
    assert len(kept) == 6 and all("gaussian" in name for name in kept), kept  # program 1: the Gaussian six
    stamps = {name: (out / "metrics" / f"{name}.npz").stat().st_mtime_ns for name in kept}

    second = subprocess.run(_command(out), capture_output=True, text=True, env=env, timeout=900)
    assert second.returncode == 0, second.stdout + second.stderr
    log = second.stdout
    assert "[1/2]" in log and "done in an earlier run, kept" in log
    assert log.count("runs in one program") == 1 and "[2/2]" in log  # only the Beta program ran
    assert {name: (out / "metrics" / f"{name}.npz").stat().st_mtime_ns for name in kept} == stamps
    names = sorted(c["name"] for c in json.loads((out / "sweep.json").read_text())["configurations"])
    assert len(names) == 9 and sum("beta" in n for n in names) == 3
    report = (out / "report.md").read_text()
    for section in ("beta-vs-gaussian:", "clip-vs-kl:", "kl-direction:", "reward-scaling:", "## Per task"):
        assert section in report
    assert "## Programs" in report and report.count("| inverted-pendulum_") >= 2
    assert not (out / "programs").exists() or not any((out / "programs").iterdir())  # finished: checkpoints gone
