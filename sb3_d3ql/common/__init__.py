"""Generic building blocks (any discrete-action Gymnasium env): replay buffers, exploration."""

from sb3_d3ql.common.buffers import SemiMDPReplayBuffer
from sb3_d3ql.common.prioritized import PrioritizedReplayBuffer, PrioritizedReplayBufferSamples

__all__ = ["PrioritizedReplayBuffer", "PrioritizedReplayBufferSamples", "SemiMDPReplayBuffer"]
