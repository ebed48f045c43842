#!/usr/bin/env python3
"""Peer for the rover egress planner: scikit-image's minimum-cost-path search (MCP_Geometric)
on the cost grid that `pinpoint plan --mcp` writes.

Input: a folder (--dir) holding
  cost.f32   rows * cols little-endian float32, row-major, row 0 north: the per-cell terrain
             cost factor (NaN or inf where the rover cannot stand: impassable);
  spec.json  {"rows", "cols", "cell_size_m", "start": [row, col], "distance_m"}.

MCP_Geometric prices a move between the centres of cells a and b, offset o apart, at
|o| * (cost[a] + cost[b]) / 2 (times the cell size here), as the Rust side does; it accepts
only the 8 neighbours. The search floods the grid from the start and the answer is the
cheapest goal cell (centre at least distance_m from the start's). It floods rather than
stopping at the first goal it settles because handing scikit-image the goal cells as `ends`
costs time in their number (about 70 us each in 0.26: 11 s for 160 000 of them on a 600²
grid that floods in 0.17 s), and a 500 m egress on 2048² has a million goal cells.
The same over the 16 offsets of the Rust lattice (8 neighbours and 8 knight moves) needs
MCP_Flexible with that travel cost overloaded in Python (about 5x slower); it runs when the
grid has at most --max-cells-16 cells. Both times include building the MCP object.

Output (stdout, one JSON object): mcp_cost, mcp_ms, mcp_end [row, col] (MCP_Geometric,
8-connected), mcp16_cost, mcp16_ms, mcp16_end (MCP_Flexible, 16 offsets, or null with
mcp16_skipped), peer (versions). Costs are null when no goal cell is reachable.

Run by the Rust side (pinpoint_client::plan_cmd::compare_with_mcp); needs the venv of
scripts/peer-venv.sh.
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import skimage
from skimage.graph import MCP_Flexible, MCP_Geometric

# (east, north) lattice steps of the Rust planner, counter-clockwise from east.
STEPS = [(1, 0), (2, 1), (1, 1), (1, 2), (0, 1), (-1, 2), (-1, 1), (-2, 1),
         (-1, 0), (-2, -1), (-1, -1), (-1, -2), (0, -1), (1, -2), (1, -1), (2, -1)]
# The same as (row, col) offsets: rows grow southward.
OFFSETS16 = [(-n, e) for (e, n) in STEPS]


class Geometric16(MCP_Flexible):
    """MCP_Geometric's travel cost over any offsets (MCP_Geometric takes only |o_i| <= 1)."""

    def travel_cost(self, old_cost, new_cost, offset_length):
        return 0.5 * (old_cost + new_cost) * offset_length


def cheapest_goal(cost, start, goal, cell, sixteen):
    """Floods MCP from start; returns (cheapest goal cost m or None, ms, its cell or None)."""
    t = time.perf_counter()
    if sixteen:
        mcp = Geometric16(cost, offsets=OFFSETS16)
        # MCP_Flexible starts from the start cell's cost; MCP_Geometric from 0.
        offset = cost[start]
    else:
        mcp = MCP_Geometric(cost, fully_connected=True)
        offset = 0.0
    cumulative, _ = mcp.find_costs([start])
    reached = np.where(goal, cumulative - offset, np.inf)
    index = np.unravel_index(np.argmin(reached), reached.shape)
    ms = (time.perf_counter() - t) * 1e3
    best = reached[index]
    if not np.isfinite(best):
        return None, ms, None
    return float(best) * cell, ms, [int(index[0]), int(index[1])]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dir", required=True, type=pathlib.Path,
                        help="folder with cost.f32 and spec.json")
    parser.add_argument("--max-cells-16", type=int, default=5_000_000,
                        help="largest grid for the 16-offset MCP_Flexible run (default 5e6)")
    args = parser.parse_args()
    try:
        spec = json.loads((args.dir / "spec.json").read_text())
        rows, cols = int(spec["rows"]), int(spec["cols"])
        cell = float(spec["cell_size_m"])
        start = (int(spec["start"][0]), int(spec["start"][1]))
        distance = float(spec["distance_m"])
        cost = np.fromfile(args.dir / "cost.f32", dtype="<f4")
    except (OSError, KeyError, ValueError, TypeError) as e:
        print(f"compare_egress_mcp.py: bad input in {args.dir}: {e}", file=sys.stderr)
        return 2
    if cost.size != rows * cols:
        print(f"compare_egress_mcp.py: cost.f32 has {cost.size} values, expected {rows * cols}",
              file=sys.stderr)
        return 2
    cost = cost.reshape(rows, cols).astype(np.float64)
    cost[~np.isfinite(cost)] = np.inf
    rr, cc = np.mgrid[0:rows, 0:cols]
    goal = np.hypot(rr - start[0], cc - start[1]) * cell >= distance

    mcp_cost, mcp_ms, mcp_end = cheapest_goal(cost, start, goal, cell, sixteen=False)
    out = {"mcp_cost": mcp_cost, "mcp_ms": mcp_ms, "mcp_end": mcp_end}
    if rows * cols <= args.max_cells_16:
        c16, ms16, end16 = cheapest_goal(cost, start, goal, cell, sixteen=True)
        out.update({"mcp16_cost": c16, "mcp16_ms": ms16, "mcp16_end": end16})
    else:
        out.update({"mcp16_cost": None, "mcp16_ms": None, "mcp16_end": None,
                    "mcp16_skipped": f"{rows * cols} cells > --max-cells-16 {args.max_cells_16}"})
    print(json.dumps({
        **out,
        "peer": f"scikit-image {skimage.__version__} MCP_Geometric, numpy {np.__version__}",
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
