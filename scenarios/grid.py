"""Synthetic arterial grid scenarios, built with SUMO's ``netgenerate``.

``build_grid(rows, cols, out_dir)`` writes a scenario folder (same format as
``colorado_springs``):

- a ``rows x cols`` grid of 4-way intersections (ids as netgenerate names them: column
  letter(s) + row number, ``A0`` bottom left), ``block_length`` apart, every edge
  ``lanes`` lanes per direction at ``speed`` m/s; ``--grid.attach-length`` adds one
  two-way fringe edge at every boundary side (fringe nodes ``left<r>``, ``right<r>``,
  ``bottom<c>``, ``top<c>``), so every boundary intersection has an incoming and an
  outgoing edge on each side;
- ``signalized.net.xml.gz``: every grid intersection is a traffic light with SUMO's
  default static program (``--tls.set`` on all of them, ``--tls.default-type static``):
  two phases (N-S, E-W), each green + yellow, left turns permissive (``g``);
- ``unsignalized.net.xml.gz``: the same netgenerate command with priority junctions
  (``--default-junction-type priority``, no tls): right-of-way from priority rules. With
  all streets equal, netconvert picks one street of each junction as the major road;
  ``scenario.json`` records which (``grid.major_road``). Junction and edge ids are the
  same in both variants (checked);
- ``demand.csv``: from every fringe origin (2*(rows+cols) of them) one straight-through
  route to the opposite side and, at every intersection along that line, a left and a
  right turning route (one turn, then straight to the boundary: a shortest path). The
  origin's rate ``rate_per_origin`` (veh/s) is split ``1 - turn_share`` straight and
  ``turn_share`` evenly over the turning routes. On a square grid this puts about
  ``rate_per_origin`` on every approach of every intersection;
- ``controlled``: all grid intersections (rows*cols), in row-major order from ``A0``
  (``grid.junction_grid_index`` in ``scenario.json`` maps each to ``[row, col]``, row 0
  at the bottom, col 0 at the left).

Default load: 0.1 veh/s = 360 veh/h per origin (about 360 veh/h on every approach of a
square grid, 180 veh/h per lane): moderate, both variants flow without insertion
backlog. See :data:`DEFAULT_RATE_PER_ORIGIN` for the calibration runs; raise
``rate_per_origin`` to 0.115-0.13 veh/s for a grid whose unsignalized variant is close
to saturation.

Deterministic (same arguments and SUMO version give byte-identical files) and atomic
(built in a temporary folder beside ``out_dir``, then renamed into place).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from narl_highway.demand import DemandTable

from ._tools import (
    read_net, read_net_tables, green_foe_pairs, staged_folder, route_problems, run_tool, sha256_file,
    sumo_version, write_normalized_gz,
)

BUILDER_VERSION = 1
MIN_SIZE, MAX_SIZE = 1, 64

DEFAULT_RATE_PER_ORIGIN = 0.1
"""veh/s per fringe origin (360 veh/h): a moderate load.

Calibration (SUMO 1.28 via libsumo, HV only with the shared IDM type, 1 s step, Poisson
departures over 1500 s with seed 0, mean waiting per passage in the 30 m zones for
passages starting after 500 s; signalized / unsignalized):

=========  ============  ================  ===========================================
grid       veh/s/origin  waiting (s)       note
=========  ============  ================  ===========================================
3x3        0.05          6.5 / 0.9
3x3        0.10          7.8 / 7.2         default: no backlog in either variant
3x3        0.115         7.9 / 14.2        unsignalized near saturation
3x3        0.13          8.6 / 18.9        unsignalized: 54 vehicles never inserted
3x3        0.15          9.7 / 20.4        unsignalized breaks down (262 not inserted)
3x3        0.20          13.7 / 21.6       unsignalized: 1022 not inserted
5x5        0.10          9.1 / 5.9
5x5        0.11          9.3 / 10.6
=========  ============  ================  ===========================================
"""
DEFAULT_TURN_SHARE = 0.4
DEFAULTS = {"duration": 1500, "warmup": 500, "rv_rate": 0.6, "step_length": 1.0}

_SIDES = {(-1, 0): "west", (1, 0): "east", (0, -1): "south", (0, 1): "north"}


def check_size(rows, cols) -> None:
    """Raise ValueError unless rows and cols are integers in [1, 64]."""
    for name, v in (("rows", rows), ("cols", cols)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"grid {name} must be an integer in [{MIN_SIZE}, {MAX_SIZE}], got {v!r}")
        if not MIN_SIZE <= int(v) <= MAX_SIZE:
            raise ValueError(f"grid {name} must be in [{MIN_SIZE}, {MAX_SIZE}], got {v!r}")


def default_parameters() -> dict:
    """The parameters :func:`ensure_grid` builds with (recorded in scenario.json)."""
    return {"seed": 0, "block_length": 200.0, "lanes": 2, "speed": 13.89,
            "rate_per_origin": DEFAULT_RATE_PER_ORIGIN, "turn_share": DEFAULT_TURN_SHARE}


def _check_float(name: str, v, low: float, high: float) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or not low <= f <= high:
        raise ValueError(f"{name} must be in [{low:g}, {high:g}], got {v!r}")
    return f


def build_grid(
    rows: int, cols: int, out_dir: str | Path, seed: int = 0, block_length: float = 200.0, lanes: int = 2,
    speed: float = 13.89, rate_per_origin: float = DEFAULT_RATE_PER_ORIGIN, turn_share: float = DEFAULT_TURN_SHARE,
) -> Path:
    """Build a ``rows x cols`` arterial grid scenario into ``out_dir``; return ``out_dir``.

    ``block_length`` m between intersections (also the fringe edge length), ``lanes``
    per direction, ``speed`` m/s, ``rate_per_origin`` veh/s from each of the
    ``2*(rows+cols)`` fringe origins, of which ``turn_share`` turns once. ``seed`` is
    passed to netgenerate (a regular grid uses no randomness, so it does not change the
    files today) and recorded. An existing scenario folder at ``out_dir`` is replaced;
    a non-empty folder without ``scenario.json`` is refused.
    """
    check_size(rows, cols)
    rows, cols = int(rows), int(cols)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(lanes, bool) or not isinstance(lanes, (int, np.integer)) or not 1 <= lanes <= 8:
        raise ValueError(f"lanes (per direction) must be an integer in [1, 8], got {lanes!r}")
    block_length = _check_float("block_length", block_length, 20.0, 10_000.0)
    speed = _check_float("speed", speed, 0.1, 70.0)
    rate_per_origin = _check_float("rate_per_origin", rate_per_origin, 0.0, 10.0)
    turn_share = _check_float("turn_share", turn_share, 0.0, 1.0)
    params = {"seed": int(seed), "block_length": block_length, "lanes": int(lanes), "speed": speed,
              "rate_per_origin": rate_per_origin, "turn_share": turn_share}

    out_dir = Path(out_dir).resolve()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with staged_folder(out_dir, f".{out_dir.name}.work-", work_beside=True) as (tmp, work):
        base = [
            "netgenerate", "--grid", "--grid.x-number", str(cols), "--grid.y-number", str(rows),
            "--grid.length", repr(block_length), "--grid.attach-length", repr(block_length),
            "--default.lanenumber", str(int(lanes)), "--default.speed", repr(speed),
            "--no-turnarounds", "true", "--seed", str(int(seed)),
        ]
        cmd_uns = base + ["--default-junction-type", "priority", "-o", "unsignalized.net.xml"]
        run_tool(cmd_uns, work)
        uns = read_net(work / "unsignalized.net.xml")
        layout = _layout(uns, rows, cols)
        controlled = layout["controlled"]
        cmd_sig = base + ["--default-junction-type", "priority", "--tls.set", ",".join(controlled),
                          "--tls.default-type", "static", "-o", "signalized.net.xml"]
        run_tool(cmd_sig, work)
        sig = read_net(work / "signalized.net.xml", withPrograms=True)

        demand = _demand(uns, layout, rate_per_origin, turn_share)
        _verify(sig, uns, controlled, demand)
        tables = read_net_tables(work / "signalized.net.xml")
        gg = green_foe_pairs(tables, "G")
        if gg:
            raise RuntimeError(f"grid signal program lets foe streams go together: {gg[:2]}")

        write_normalized_gz(work / "signalized.net.xml", tmp / "signalized.net.xml.gz")
        write_normalized_gz(work / "unsignalized.net.xml", tmp / "unsignalized.net.xml.gz")
        demand.write_csv(tmp / "demand.csv")
        prog = tables.programs[controlled[0]]
        n_origins = len(layout["origins"])
        meta = {
            "name": f"grid-{rows}x{cols}",
            "description": (
                f"Synthetic {rows}x{cols} arterial grid: {rows * cols} four-way intersection{'s' if rows * cols > 1 else ''} "
                f"{block_length:g} m apart, "
                f"{lanes} lane(s) per direction at {speed:g} m/s, {n_origins} fringe origins at "
                f"{rate_per_origin * 3600:g} veh/h each ({demand.total_rate * 3600:g} veh/h in total)."
            ),
            "signalized_net": "signalized.net.xml.gz",
            "unsignalized_net": "unsignalized.net.xml.gz",
            "demand": "demand.csv",
            "controlled": controlled,
            "provenance": {
                "summary": "Generated by narl_highway.scenarios.grid.build_grid with SUMO netgenerate.",
                "commands": [
                    " ".join(cmd_uns),
                    " ".join(cmd_sig[: cmd_sig.index("--tls.set") + 1]) + " <controlled, comma separated> "
                    + " ".join(cmd_sig[cmd_sig.index("--tls.set") + 2:]),
                    "both outputs: time stamp removed from the XML header comment, gzip (level 9, mtime 0)",
                ],
                "sumo_version": sumo_version("netgenerate"),
                "outputs_sha256": {n: sha256_file(tmp / n) for n in ("signalized.net.xml.gz", "unsignalized.net.xml.gz", "demand.csv")},
            },
            "license": "Generated data, no third-party content; may be used without restriction (CC0-1.0).",
            "attribution": "none required (synthetic network generated with Eclipse SUMO netgenerate)",
            "defaults": dict(DEFAULTS),
            "grid": {
                "rows": rows, "cols": cols, "builder_version": BUILDER_VERSION, "parameters": params,
                "origins": n_origins, "routes": len(demand.routes),
                "rate_per_origin_veh_per_h": rate_per_origin * 3600.0,
                "total_rate_veh_per_s": demand.total_rate,
                "signal_program": [{"duration_s": d, "state": s} for d, s in prog],
                "major_road": layout_major_road(uns, layout),
                "junction_grid_index": {j: list(rc) for j, rc in layout["index"].items()},
            },
        }
        (tmp / "scenario.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    return out_dir


# --------------------------------------------------------------------------------------
# Layout and demand
# --------------------------------------------------------------------------------------


def _layout(net, rows: int, cols: int) -> dict:
    """Grid indices of the intersections and the fringe nodes beside them."""
    nodes = net.getNodes()
    inner = [n for n in nodes if len(_neighbours(n)) > 1]
    fringe = [n for n in nodes if len(_neighbours(n)) == 1]
    if len(inner) != rows * cols or len(fringe) != 2 * (rows + cols):
        raise RuntimeError(f"netgenerate grid has {len(inner)} intersections and {len(fringe)} fringe nodes, "
                           f"expected {rows * cols} and {2 * (rows + cols)}")
    xs = sorted({round(n.getCoord()[0], 2) for n in inner})
    ys = sorted({round(n.getCoord()[1], 2) for n in inner})
    if len(xs) != cols or len(ys) != rows:
        raise RuntimeError("netgenerate grid: intersections are not on a regular grid")
    index = {}
    at = {}
    for n in inner:
        c, r = xs.index(round(n.getCoord()[0], 2)), ys.index(round(n.getCoord()[1], 2))
        index[n.getID()] = (r, c)
        at[(r, c)] = n.getID()
    fringe_at = {}  # (intersection id, side) -> fringe node id
    for f in fringe:
        (n,) = _neighbours(f)
        dx, dy = f.getCoord()[0] - n.getCoord()[0], f.getCoord()[1] - n.getCoord()[1]
        d = (int(np.sign(round(dx, 2))), int(np.sign(round(dy, 2))))
        if d not in _SIDES:
            raise RuntimeError(f"fringe node {f.getID()} is not straight beside {n.getID()}")
        fringe_at[(n.getID(), d)] = f.getID()
    controlled = [at[(r, c)] for r in range(rows) for c in range(cols)]
    origins = []  # (fringe id, first intersection (r, c), heading (dc, dr)); W, S, E, N sides in order
    for r in range(rows):
        origins.append((fringe_at[(at[(r, 0)], (-1, 0))], (r, 0), (1, 0)))
    for c in range(cols):
        origins.append((fringe_at[(at[(0, c)], (0, -1))], (0, c), (0, 1)))
    for r in range(rows):
        origins.append((fringe_at[(at[(r, cols - 1)], (1, 0))], (r, cols - 1), (-1, 0)))
    for c in range(cols):
        origins.append((fringe_at[(at[(rows - 1, c)], (0, 1))], (rows - 1, c), (0, -1)))
    return {"rows": rows, "cols": cols, "at": at, "index": {j: index[j] for j in controlled},
            "fringe_at": fringe_at, "controlled": controlled, "origins": origins}


def _neighbours(node) -> set:
    return {e.getToNode() for e in node.getOutgoing()} | {e.getFromNode() for e in node.getIncoming()}


def _walk(layout: dict, start: tuple[int, int], heading: tuple[int, int]) -> tuple[list[str], str]:
    """Intersections from ``start`` straight on in ``heading`` to the boundary, and the fringe node beyond."""
    rows, cols, at = layout["rows"], layout["cols"], layout["at"]
    r, c = start
    path = []
    while 0 <= r < rows and 0 <= c < cols:
        path.append(at[(r, c)])
        r, c = r + heading[1], c + heading[0]
    return path, layout["fringe_at"][(path[-1], heading)]


def _demand(net, layout: dict, rate: float, turn_share: float) -> DemandTable:
    edge_between = {}
    for e in net.getEdges():
        edge_between[(e.getFromNode().getID(), e.getToNode().getID())] = e.getID()
    ids, routes, rates = [], [], []

    def add(origin: str, nodes: list[str], r: float) -> None:
        seq = [origin] + nodes
        ids.append(f"{origin}-{nodes[-1]}")
        routes.append(tuple(edge_between[(a, b)] for a, b in zip(seq, seq[1:])))
        rates.append(round(r, 12))  # drop float noise such as 0.020000000000000004

    for origin, start, h in layout["origins"]:
        line, exit_node = _walk(layout, start, h)
        add(origin, line + [exit_node], rate * (1.0 - turn_share))
        if turn_share <= 0:
            continue
        per_turn = rate * turn_share / (2 * len(line))
        for k, node in enumerate(line):
            r, c = layout["index"][node]
            for turn in ((-h[1], h[0]), (h[1], -h[0])):  # left, then right
                rest, exit2 = _walk(layout, (r + turn[1], c + turn[0]), turn) if _inside(layout, r + turn[1], c + turn[0]) \
                    else ([], layout["fringe_at"][(node, turn)])
                add(origin, line[: k + 1] + rest + [exit2], per_turn)
    return DemandTable(tuple(ids), tuple(routes), np.array(rates))


def _inside(layout: dict, r: int, c: int) -> bool:
    return 0 <= r < layout["rows"] and 0 <= c < layout["cols"]


def _verify(sig, uns, controlled: list[str], demand: DemandTable) -> None:
    problems = []
    sig_ids = {n.getID() for n in sig.getNodes()}
    if sig_ids != {n.getID() for n in uns.getNodes()}:
        problems.append("junction ids differ between the variants")
    if {e.getID() for e in sig.getEdges()} != {e.getID() for e in uns.getEdges()}:
        problems.append("edge ids differ between the variants")
    for j in controlled:
        if j not in sig_ids or sig.getNode(j).getType() != "traffic_light":
            problems.append(f"signalized: {j} is not a traffic light")
        elif uns.getNode(j).getType() == "traffic_light":
            problems.append(f"unsignalized: {j} is a traffic light")
    for name, net in (("signalized", sig), ("unsignalized", uns)):
        problems += [f"{name}: {p}" for p in route_problems(net, demand.routes, demand.route_ids)]
    if problems:
        raise RuntimeError("grid checks failed:\n  " + "\n  ".join(problems[:40]))


def layout_major_road(net, layout: dict) -> dict:
    """Which street has right of way at the unsignalized intersections: counts of
    junctions whose non-yielding straight movements run north-south / east-west."""
    counts = {"north-south": 0, "east-west": 0, "other": 0}
    for j in layout["controlled"]:
        node = net.getNode(j)
        major = set()
        for e in node.getIncoming():
            for lane in e.getLanes():
                for conn in lane.getOutgoing():
                    if conn.getDirection() == "s" and conn.getState() == "M":
                        dx = e.getToNode().getCoord()[0] - e.getFromNode().getCoord()[0]
                        major.add("east-west" if abs(dx) > 1e-6 else "north-south")
        counts[major.pop() if len(major) == 1 else "other"] += 1
    return counts
