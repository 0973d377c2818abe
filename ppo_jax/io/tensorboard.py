"""TensorBoard logs of a run: every metric per iteration, one TensorBoard run per seed (tensorboardX).

Layout: `RUN/tensorboard/seed_K/events.out.tfevents...`, one scalar tag per metric, the step being
the iteration (1-based); `env_steps` (per seed) is a tag too, for plotting against samples. A NaN
(`eval_return` between evaluations) is left out. A metric with several values per iteration (a
tabular policy's logits, say) is logged as a histogram per iteration, plus one scalar per entry
when it has at most `MAX_SCALARS` entries. `advantage_hist` is already a histogram (counts over
ppo_jax.core.advantage_histogram.EDGES) and is logged as one, with its own bins.

Written from the host metrics when the run ends (or stops early), into a temporary folder renamed
into place, so a resumed run replaces the logs whole instead of appending duplicate steps.

    tensorboard --logdir RUN/tensorboard
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from tensorboardX import FileWriter
from tensorboardX.proto import event_pb2
from tensorboardX.proto.summary_pb2 import Summary
from tensorboardX.summary import histogram, histogram_raw

from ppo_jax.core import advantage_histogram
from ppo_jax.io import run_folder
from ppo_jax.io.atomic import atomic_folder

FOLDER = run_folder.TENSORBOARD
MAX_SCALARS = 8  # a vector metric with more entries is only a histogram (100 arms: 100 tags is noise)
HISTOGRAM_BINS = 30  # fixed: numpy's "auto" bins cost a percentile per call, more than the rest of the writing


def write_tensorboard(run_dir: Path, metrics: Mapping[str, np.ndarray], seeds: Sequence[int], batch_size: int) -> Path:
    """Writes RUN/tensorboard/seed_K/ for every seed from metrics [seeds, iterations, ...]; returns the folder."""
    run_dir = Path(run_dir)
    with atomic_folder(run_dir, FOLDER) as tmp:
        arrays = {name: np.asarray(value) for name, value in metrics.items()}
        iterations = next(iter(arrays.values())).shape[1] if arrays else 0
        for s, seed in enumerate(seeds):
            writer = FileWriter(str(tmp / f"seed_{seed}"), flush_secs=3600)
            try:
                for i in range(iterations):
                    # One event per iteration holding every metric: one event per tag would cost a write per metric.
                    values = [Summary.Value(tag="env_steps", simple_value=float((i + 1) * batch_size))]
                    for name, value in arrays.items():
                        values.extend(_values(name, value[s, i]))
                    writer.add_summary(Summary(value=values), i + 1)
            finally:
                writer.close()
    return run_dir / FOLDER


def _values(name: str, value: np.ndarray) -> list:
    if name == advantage_histogram.METRIC:
        return _counted(name, value)
    flat = np.asarray(value, dtype=np.float64).reshape(-1)
    if flat.size == 1:
        # NaN marks "not measured at this iteration" (eval_return between evaluations): no point.
        return [Summary.Value(tag=name, simple_value=float(flat[0]))] if np.isfinite(flat[0]) else []
    out = []
    finite = flat[np.isfinite(flat)]
    if finite.size:
        out.extend(histogram(name, finite, HISTOGRAM_BINS).value)
    if flat.size <= MAX_SCALARS:
        out.extend(Summary.Value(tag=f"{name}/{j}", simple_value=float(x)) for j, x in enumerate(flat))
    return out


def _counted(name: str, counts: np.ndarray) -> list:
    """A histogram counted over advantage_histogram.EDGES as TensorBoard's own: its buckets are
    those bins, the overflow bins drawn one bin width beyond +-LIMIT (TensorBoard's limits are
    finite); the sums are of the bins' midpoints."""
    beyond = advantage_histogram.LIMIT + advantage_histogram.BIN_WIDTH
    edges = advantage_histogram.EDGES.copy()
    edges[0], edges[-1] = -beyond, beyond
    counts = np.asarray(counts, np.float64).reshape(-1)
    filled = np.flatnonzero(counts)
    if not filled.size:
        return []
    mids = (edges[:-1] + edges[1:]) / 2
    summary = histogram_raw(
        name,
        min=float(edges[filled[0]]),
        max=float(edges[filled[-1] + 1]),
        num=float(counts.sum()),
        sum=float(counts @ mids),
        sum_squares=float(counts @ mids**2),
        bucket_limits=edges[1:].tolist(),
        bucket_counts=counts.tolist(),
    )
    return list(summary.value)


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...]} of one seed's event files (for tests and notebooks)."""
    out: dict[str, list[tuple[int, float]]] = {}
    for step, v in _summary_values(logdir):
        if v.HasField("simple_value"):
            out.setdefault(v.tag, []).append((step, float(v.simple_value)))
    return out


def read_histograms(logdir: Path) -> dict[str, list[tuple[int, np.ndarray, np.ndarray]]]:
    """{tag: [(step, bucket limits, bucket counts), ...]} of one seed's event files (for tests)."""
    out: dict[str, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    for step, v in _summary_values(logdir):
        if v.HasField("histo"):
            out.setdefault(v.tag, []).append((step, np.asarray(v.histo.bucket_limit), np.asarray(v.histo.bucket)))
    return out


def _summary_values(logdir: Path):
    """(step, Summary.Value) of every value in one seed's event files, in file order."""
    for path in sorted(Path(logdir).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        pos = 0
        while pos + 12 <= len(data):
            # TFRecord framing: u64 length, u32 crc of it, payload, u32 crc of the payload.
            length = int.from_bytes(data[pos : pos + 8], "little")
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + length])
            pos += 12 + length + 4
            for v in event.summary.value:
                yield int(event.step), v
