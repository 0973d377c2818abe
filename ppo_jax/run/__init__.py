"""Running compiled programs: the host loop over chunks, the runtime and compilation cache, device meshes,
checkpoints and throughput benchmarks."""
