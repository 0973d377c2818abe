"""What a run leaves on disk and how it is read back: atomic writes, the run folder, metrics and summaries,
saved policies, statistics, figures, TensorBoard logs and renders."""
