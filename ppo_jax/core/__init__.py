"""The algorithm: pure functions over pytrees (config, distributions, objectives, advantages, networks, acting,
rollout, the training scan, evaluation). Nothing here touches files or devices."""
