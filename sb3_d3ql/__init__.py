"""sb3-d3ql: D3QL and transfer learning for Stable-Baselines3 (see the README)."""

__version__ = "0.1.0"
