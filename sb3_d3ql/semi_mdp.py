"""Alias of :mod:`sb3_d3ql.common.buffers`, so that replay buffers pickled under this name load."""

from sb3_d3ql.common.buffers import SemiMDPReplayBuffer

__all__ = ["SemiMDPReplayBuffer"]
