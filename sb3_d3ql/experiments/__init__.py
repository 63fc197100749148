"""The paper's experiments: one module per experiment, each behind an ``sb3-d3ql`` subcommand."""
