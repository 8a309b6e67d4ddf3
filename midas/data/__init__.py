"""Episodes on disk (LeRobot v3.0 layout) and chunk-level replay with success balancing."""

from midas.data.episodes import Episode, read_episodes, write_episodes
from midas.data.replay import SuccessBalancedReplay, TransitionBuffer, episode_to_chunks, make_replay

__all__ = ["Episode", "SuccessBalancedReplay", "TransitionBuffer", "episode_to_chunks", "make_replay", "read_episodes",
           "write_episodes"]
