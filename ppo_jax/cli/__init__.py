"""The `ppo-jax` command line: one module per subcommand, their shared helpers in `common`."""
