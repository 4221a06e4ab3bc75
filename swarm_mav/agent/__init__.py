"""Decentralised flight: one agent per vehicle, neighbours talking over Zenoh (issue 12).

Pure pieces (no sockets, no clocks): `row` (vehicle i's row of the law on the central core),
`message` (the state message's wire format), `neighbours` (the freshness buffer) and
`swarm_mav.control.delay` (the delayed-data certificate). The shell: `bus` (Zenoh), `loop`
(one vehicle's formation phase), `launch` (`run --agents`), `merge` (one fleet record).
"""
