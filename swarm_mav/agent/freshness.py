"""How old a neighbour's state may be before the neighbour counts as lost: derived, not guessed.

An in-neighbour's newest state is older than one control period T for three reasons:

- added delay D (the network's, or the agent's own `--delay-ms` fault injection): every state
  arrives D late;
- lost messages: with each state dropped independently with probability q, the newest one is
  k + 1 periods old after k consecutive drops, which happens with probability q**k;
- scheduling: a loaded computer runs an agent late. Without any fault, neighbour ages on this
  project's 2-core test machine with 12 agents reached 0.28 s: one period plus 0.24 s.

The bound must cover the drops of a whole flight without a false loss, since one agent that
counts a live neighbour as lost makes the whole fleet drop it (the central watch's rule). Over a
flight the fleet receives M = (graph edges) x (rate) x (duration) states; by the union bound the
chance that some run of k consecutive drops happens anywhere is at most M q**k. The smallest k
with M q**k <= `FALSE_LOSS_PROBABILITY` gives

    max_age = D + (k + 1) T + SCHEDULING_ALLOWANCE_S

The other side of the trade is stability: the agent then checks the delayed-data certificate
(`swarm_mav.control.delay`) at that bound and refuses to arm when it fails (`check_delay`).
Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["FALSE_LOSS_PROBABILITY", "SCHEDULING_ALLOWANCE_S", "Freshness", "consecutive_drops", "freshness_bound"]

FALSE_LOSS_PROBABILITY = 1e-3  # chance per flight that drops alone make a live neighbour look lost
SCHEDULING_ALLOWANCE_S = 0.25  # the measured fault-free excess age (0.24 s) on a loaded 2-core machine


def consecutive_drops(drop: float, messages: float, p_false: float = FALSE_LOSS_PROBABILITY) -> int:
    """Smallest k such that, among `messages` states each dropped with probability `drop`, a run
    of k consecutive drops anywhere has probability at most p_false (union bound: messages * drop**k)."""
    if not 0.0 <= drop < 1.0:
        raise ValueError(f"drop probability must be in [0, 1), got {drop}")
    if drop == 0.0:
        return 0
    return max(1, math.ceil(math.log(p_false / messages) / math.log(drop) - 1e-12))


@dataclass(frozen=True)
class Freshness:
    max_age_s: float
    drops: int  # consecutive drops the bound covers
    messages: int  # neighbour states the fleet receives in the flight

    def line(self) -> str:
        return (f"neighbour freshness bound {1000 * self.max_age_s:.0f} ms (covers {self.drops} consecutive "
                f"drops among {self.messages} states, the delay and {1000 * SCHEDULING_ALLOWANCE_S:.0f} ms of "
                "scheduling)")


def freshness_bound(*, rate_hz: float, delay_s: float, drop: float, edges: int, duration_s: float,
                    p_false: float = FALSE_LOSS_PROBABILITY,
                    allowance_s: float = SCHEDULING_ALLOWANCE_S) -> Freshness:
    """The bound for a fleet whose graph has `edges` (sum of in-degrees), flying `duration_s` at
    `rate_hz`, with states `delay_s` late and each dropped with probability `drop`."""
    if not rate_hz > 0 or not delay_s >= 0 or not duration_s > 0 or edges < 0:
        raise ValueError(f"need rate_hz > 0, delay_s >= 0, duration_s > 0, edges >= 0; got "
                         f"{rate_hz}, {delay_s}, {duration_s}, {edges}")
    messages = int(math.ceil(edges * rate_hz * duration_s))
    k = consecutive_drops(drop, max(messages, 1), p_false)
    return Freshness(delay_s + (k + 1) / rate_hz + allowance_s, k, messages)
