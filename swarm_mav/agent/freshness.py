"""How old a neighbour's state may be before the neighbour counts as lost: derived, not guessed.

An in-neighbour's newest state is older than one control period T for three reasons:

- added delay D (the network's, or the agent's own `--delay-ms` fault injection): every state
  arrives D late;
- lost messages: with each state dropped independently with probability q, the newest one is
  k + 1 periods old after k consecutive drops, which happens with probability q**k;
- a neighbour that is silent: its computer stalls, its radio fades. The central watch gives a
  silent vehicle the mission's `safety.link_timeout_s` before it counts as lost, and so does an
  agent, on top of what the delay and the drops explain. (A neighbour whose process dies is seen
  sooner: its Zenoh liveliness token goes.) On this project's loaded 2-core test machine, twelve
  agents stalled for 0.3 s and more when the load average passed 8.

The bound must cover the drops of a whole flight without a false loss, since one agent that
counts a live neighbour as lost makes the whole fleet drop it (the central watch's rule). Over a
flight the fleet receives M = (graph edges) x (rate) x (duration) states; by the union bound the
chance that some run of k consecutive drops happens anywhere is at most M q**k. The smallest k
with M q**k <= `FALSE_LOSS_PROBABILITY` gives

    max_age = D + (k + 1) T + link_timeout

The other side of the trade is stability: the agent then checks the delayed-data certificate
(`swarm_mav.control.delay`) at that bound and refuses to arm when it fails (`check_delay`).
Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["FALSE_LOSS_PROBABILITY", "Freshness", "consecutive_drops", "freshness_bound"]

FALSE_LOSS_PROBABILITY = 1e-3  # chance per flight that drops alone make a live neighbour look lost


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
    silence_s: float  # the link timeout on top

    def line(self) -> str:
        return (f"neighbour freshness bound {1000 * self.max_age_s:.0f} ms (the delay, {self.drops} consecutive "
                f"drops among {self.messages} states, and the link timeout {self.silence_s:g} s)")


def freshness_bound(*, rate_hz: float, delay_s: float, drop: float, edges: int, duration_s: float,
                    link_timeout_s: float, p_false: float = FALSE_LOSS_PROBABILITY) -> Freshness:
    """The bound for a fleet whose graph has `edges` (sum of in-degrees), flying `duration_s` at
    `rate_hz`, with states `delay_s` late and each dropped with probability `drop`."""
    if not rate_hz > 0 or not delay_s >= 0 or not duration_s > 0 or edges < 0 or not link_timeout_s >= 0:
        raise ValueError(f"need rate_hz > 0, delay_s >= 0, duration_s > 0, edges >= 0, link_timeout_s >= 0; got "
                         f"{rate_hz}, {delay_s}, {duration_s}, {edges}, {link_timeout_s}")
    messages = int(math.ceil(edges * rate_hz * duration_s))
    k = consecutive_drops(drop, max(messages, 1), p_false)
    return Freshness(delay_s + (k + 1) / rate_hz + link_timeout_s, k, messages, link_timeout_s)
