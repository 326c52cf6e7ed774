"""The feedback path between the plant and the daemon: transport delay and loss.

The simulator has no notion of either, so the campaign puts this between
:meth:`sitl.plant.Plant.feedback` and the daemon (in its own module; ``sitl/server.py`` and
``sitl/plant.py`` are untouched).

- Delay: a whole number of feedback periods ``d``. The daemon receives, in period ``k``, the
  feedback the plant produced in period ``k − d`` (with that period's ``time_boot_ms``); in the
  first ``d`` periods nothing arrives.
- Loss: each feedback is lost with probability ``drop_rate`` (seeded: the same run loses the
  same periods). A lost period sends the daemon nothing, so it does not tick: the plant keeps
  the last command, and a long enough gap trips the daemon's ``feedback_timeout_s`` failsafe.
"""

from __future__ import annotations

import random
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class FeedbackChannel(Generic[T]):
    """FIFO of ``delay_periods`` plus seeded Bernoulli loss. :meth:`push` one feedback per
    period; it returns the feedback delivered this period, or None."""

    def __init__(self, delay_periods: int = 0, drop_rate: float = 0.0, seed: int = 0):
        if delay_periods < 0 or not (0.0 <= drop_rate < 1.0):
            raise ValueError("delay_periods must be ≥ 0 and drop_rate in [0, 1)")
        self.delay_periods = int(delay_periods)
        self.drop_rate = float(drop_rate)
        self._rng = random.Random(f"hexlink-campaign-drop-{seed}")
        self._queue: deque[T] = deque()
        self.delivered = 0
        self.dropped = 0

    def push(self, feedback: T) -> T | None:
        self._queue.append(feedback)
        if len(self._queue) <= self.delay_periods:
            return None
        out = self._queue.popleft()
        if self.drop_rate > 0.0 and self._rng.random() < self.drop_rate:
            self.dropped += 1
            return None
        self.delivered += 1
        return out
