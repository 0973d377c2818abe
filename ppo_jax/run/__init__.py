"""Running compiled programs: the host loop over chunks and its options, the runtime and compilation cache,
device meshes and a multi-process run's parts, checkpoints and throughput benchmarks."""
