"""Random streams of a run's channels.

The channels between rovers (Fig. 1) are the mission loop's FIFO rings of message rows, with
each fleet's delay and loss (rover_mj.fleet_loop): followers never read the leader's
variables, only the last message a ring delivered. Their random draws come from one stream
per link, seeded here.
"""

from __future__ import annotations

import numpy as np


def stream_seed(seed: int, stream: int) -> int:
    """A deterministic, independent seed per random stream of a run (0: the leader's
    down-link, 1: the followers' up-links)."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])
