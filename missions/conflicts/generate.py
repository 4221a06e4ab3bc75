"""Writes the conflict corpus (issue 10) next to this file: python missions/conflicts/generate.py

Each mission is a shape change (or a flight) that collides without the safety filter:
  headon2            two vehicles swap places head-on
  line_triangle3     a line of homes 10 m apart to a triangle; `assign: none` keeps the index order,
                     in which vehicles 2 and 3 swap sides (with the default `auto` nobody crosses)
  v_to_line5         a V to a line with explicit slots chosen to cross
  antipodal24        24 vehicles on a circle, each to the antipodal slot: all cross the centre
  grid_swap100       two 50-vehicle grids swap places (100 vehicles)
  fence_flock6       a hexagon flocks north at 4 m/s and stops with its lead slot 0.5 m inside the geofence
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def rows(a: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{x:.4g}" for x in r) + "]" for r in np.asarray(a)) + "]"


def polygon(n: int, r: float) -> np.ndarray:
    ang = 2 * np.pi * np.arange(n) / n
    return r * np.column_stack([np.cos(ang), np.sin(ang)])


def write(name: str, description: str, p0: np.ndarray, formation: str, *, duration: float,
          graph: str, controller: str = "{k: 1.0, gamma: 2.0, c: 1.0}", reference: str = "{type: zero}",
          setpoint: str = "{mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 3.0}",
          safety: str = "{geofence_radius_m: 100.0, max_altitude_m: 30.0, min_separation_m: 1.5}") -> None:
    text = f"""# Conflict corpus (issue 10), written by generate.py: {description}
version: 1
name: {name}
description: "{description}"
duration_s: {duration:g}
dimension: 2
vehicles:
  count: {len(p0)}
  altitude_m: 10.0
  initial_positions: {rows(p0)}
graph: {graph}
formation:
{formation}
reference: {reference}
controller: {controller}
observer: {{type: kalman, position_noise_std_m: 0.02, initial_velocity_std_mps: 0.5}}
control_rate_hz: 50.0
setpoint: {setpoint}
safety: {safety}
"""
    (HERE / f"{name}.yaml").write_text(text)


def piecewise(a: np.ndarray, b: np.ndarray, at: float, blend: float, assign: str = "none") -> str:
    return (f"  type: piecewise\n  blend_s: {blend:g}\n  assign: {assign}\n  shapes:\n"
            f"    - {{at_s: 0.0, offsets: {rows(a)}}}\n    - {{at_s: {at:g}, offsets: {rows(b)}}}")


def main() -> None:
    two = np.array([[0.0, -10.0], [0.0, 10.0]])
    write("headon2", "two vehicles swap places head-on", two,
          piecewise(two, two[::-1], 10.0, 10.0), duration=40.0, graph="{topology: complete}")
    line = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]])
    write("line_triangle3", "a line of homes 10 m apart to a triangle, slots by index: 2 and 3 swap sides",
          line, "  type: constant\n  assign: none\n  shape: {kind: polygon, radius_m: 5.0}",
          duration=40.0, graph="{topology: complete}")
    v = np.array([[0.0, 0.0], [-3.0, 3.0], [-3.0, -3.0], [-6.0, 6.0], [-6.0, -6.0]])
    line5 = np.column_stack([np.full(5, -3.0), [0.0, -4.0, 4.0, -8.0, 8.0]])  # arms swap sides
    write("v_to_line5", "a V to a line with explicit slots that cross", v, piecewise(v, line5, 8.0, 8.0),
          duration=40.0, graph="{topology: complete}")
    ring = polygon(24, 12.0)
    write("antipodal24", "24 vehicles on a circle each to the antipodal slot", ring,
          piecewise(ring, -ring, 15.0, 15.0), duration=60.0,
          graph="{topology: circulant, offsets: [1, 2, 5]}")
    g = np.array([[4.0 * i, 4.0 * j] for i in range(5) for j in range(10)])
    a, b = g + [12.0, -18.0], g + [-28.0, -18.0]
    both = np.vstack([a, b])
    write("grid_swap100", "two 50-vehicle grids swap places", both,
          piecewise(both, np.vstack([b, a]), 25.0, 25.0), duration=80.0,
          graph="{topology: circulant, offsets: [1, 2, 5, 11]}",
          safety="{geofence_radius_m: 100.0, max_altitude_m: 30.0, min_separation_m: 1.0}")
    hexa = polygon(6, 4.0)
    write("fence_flock6", "a hexagon flocks north at 4 m/s and stops with its lead slot 0.5 m inside the geofence",
          hexa, "  type: constant\n  offsets: " + rows(hexa), duration=40.0,
          graph="{topology: ring}",
          reference=("{type: piecewise, blend_s: 1.0, segments: [{at_s: 0.0, velocity: [0.0, 0.0]}, "
                     "{at_s: 1.0, velocity: [4.0, 0.0]}, {at_s: 7.375, velocity: [0.0, 0.0]}]}"),
          setpoint="{mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 5.0}",
          safety="{geofence_radius_m: 30.0, max_altitude_m: 30.0, min_separation_m: 1.5}")


if __name__ == "__main__":
    main()
