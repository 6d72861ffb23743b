"""Build the Colorado Springs scenario folder from the reference data.

    python -m narl_highway.scenarios.build_colorado --source DIR

writes ``scenarios/colorado_springs/`` (or ``--out DIR``):

- ``signalized.net.xml.gz``: the reference net with every tlLogic made pre-timed
  (``type="actuated"`` -> ``type="static"``, ``minDur``/``maxDur`` dropped, durations
  kept), passed through ``netconvert -s ... -o ...`` so it is re-checked and written by
  the same SUMO version as the unsignalized variant.
- ``unsignalized.net.xml.gz``: ``netconvert -s colorado.net.xml --tls.discard-loaded true``
  (traffic lights removed, right-of-way from priority rules; not the "off" program).
- ``demand.csv``: one row per distinct route of the reference route file, rate = count /
  period (1000 s), ids ``r000``.. in order of first appearance.
- ``scenario.json`` and ``README.md``: provenance (sha256, commands, SUMO version),
  attribution and license, the checks made, and the known signal-plan defect.

The build is reproducible: the same inputs and SUMO version give byte-identical files
(SUMO's time stamp is removed from the XML header, gzip headers carry no time). It is
atomic: everything is built in a temporary folder that then replaces the old one.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


from narl_highway.demand import DemandTable

from . import BUILTIN_DIR
from ._tools import foe_handover, green_foe_pairs, read_net, read_net_tables, staged_folder, sha256_file, sumo_version
from .importer import build_variants, make_static, read_demand, tls_junctions  # noqa: F401 (make_static: kept importable here)
from .importer import verify as importer_verify

SOURCE_NET = "colorado.net.xml"
SOURCE_ROUTES = "colorado_1000s_3333v.rou.xml"
SOURCE_PERIOD_S = 1000.0
DEFECT_TL = "J0"  # the signal program with the known clearance defect (see the README)
OBSERVED_COLLISION_LINKS = [4, 8]  # J0 links of the SUMO collisions (see the README): victim's link, collider's link
BUILDER_VERSION = 1

DEFAULTS = {"duration": 1500, "warmup": 500, "rv_rate": 0.6, "step_length": 1.0}
ATTRIBUTION = "Map data © OpenStreetMap contributors, available under the Open Database License (ODbL) 1.0"
LICENSE = (
    "The road network is derived from OpenStreetMap data © OpenStreetMap contributors and is licensed under "
    "the Open Database License (ODbL) 1.0 (https://opendatacommons.org/licenses/odbl/1-0/); the derived nets in "
    "this folder are a Derivative Database and stay under the ODbL. The demand table is derived from a route file "
    "shared by the paper authors' group (routed with SUMO duarouter on this network)."
)


# --------------------------------------------------------------------------------------
# Steps (the generic ones are the importer's: narl scenario import)
# --------------------------------------------------------------------------------------

def build(source: Path, out_dir: Path, period: float = SOURCE_PERIOD_S, verbose: bool = True) -> dict:
    source, out_dir = Path(source).resolve(), Path(out_dir).resolve()
    src_net, src_rou = source / SOURCE_NET, source / SOURCE_ROUTES
    for p in (src_net, src_rou):
        if not p.is_file():
            raise FileNotFoundError(f"reference file missing: {p}")
    log = (lambda *a: print(*a, file=sys.stderr)) if verbose else (lambda *a: None)
    t0 = time.perf_counter()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with staged_folder(out_dir, "colorado-build-") as (tmp, work):
        # 1-2. the two variants, from inputs under relative names (so SUMO's config comment
        # holds no absolute path): the importer's steps
        done = build_variants(src_net, work, tmp, log, tag="colorado")
        cmd_sig, cmd_uns = done["commands"]

        # 3. demand: the importer's reader (routed vehicles only here), rate = count / period
        demand, got, _ = read_demand([src_rou], read_net(src_net), period)
        n_veh, last_depart = got.elements.get("vehicle", 0), got.last_depart
        if got.elements.keys() != {"vehicle"}:
            raise ValueError(f"{src_rou}: expected routed <vehicle> elements only, found {sorted(got.elements)}")
        if last_depart >= period:
            raise ValueError(f"{src_rou}: departures run to {last_depart} s, beyond the period {period} s")
        routes = demand.routes
        demand.write_csv(tmp / "demand.csv")

        # 4. checks: the importer's, plus Colorado's own (18 signals)
        checks = verify(src_net, tmp / "signalized.net.xml.gz", tmp / "unsignalized.net.xml.gz", demand)
        for k in ("programs_made_static", "phases_minDur_maxDur_dropped", "netconvert_warnings"):
            checks[k] = done[k]
        defects = analyse_tls(tmp / "signalized.net.xml.gz", src_net)

        # 5. metadata
        origins = sorted({r[0] for r in routes})
        dests = sorted({r[-1] for r in routes})
        meta = {
            "name": "colorado_springs",
            "description": (
                "Colorado Springs, CO arterial network (OpenStreetMap-derived, UTM zone 13) with the rush-hour "
                f"demand of the NARL paper: {len(routes)} routes between {len(origins)} origins and {len(dests)} "
                f"destinations, {demand.total_rate:.3f} veh/s ({demand.total_rate * 3600:.0f} veh/h); "
                f"{len(checks['controlled'])} controlled (formerly signalized) junctions."
            ),
            "signalized_net": "signalized.net.xml.gz",
            "unsignalized_net": "unsignalized.net.xml.gz",
            "demand": "demand.csv",
            "controlled": checks["controlled"],
            "traffic_light_ids": checks["traffic_light_ids"],
            "provenance": {
                "summary": (
                    "Built by narl_highway.scenarios.build_colorado from the reference network and route file; "
                    "signalized = tlLogic type actuated->static (minDur/maxDur dropped, durations kept) then "
                    "netconvert round trip; unsignalized = netconvert --tls.discard-loaded true of the unmodified "
                    "reference net; demand = distinct routes of the route file, rate = count / period."
                ),
                "sources": {
                    SOURCE_NET: {"sha256": sha256_file(src_net), "bytes": src_net.stat().st_size,
                                 "note": "written by SUMO netedit 1.18.0 (net version 1.16), from OpenStreetMap"},
                    SOURCE_ROUTES: {"sha256": sha256_file(src_rou), "bytes": src_rou.stat().st_size,
                                    "note": "written by SUMO duarouter 1.21.0", "vehicles": n_veh,
                                    "period_s": period, "last_depart_s": last_depart},
                },
                "commands": [
                    "edit: in colorado.net.xml every <tlLogic type=\"actuated\"> -> type=\"static\"; "
                    "minDur/maxDur attributes removed from <phase>; written as colorado.static.net.xml",
                    " ".join(cmd_sig),
                    " ".join(cmd_uns),
                    "both outputs: time stamp removed from the XML header comment, gzip (level 9, mtime 0)",
                ],
                "sumo_version": sumo_version("netconvert"),
                "builder": "narl_highway.scenarios.build_colorado",
                "builder_version": BUILDER_VERSION,
                "outputs_sha256": {n: sha256_file(tmp / n) for n in ("signalized.net.xml.gz", "unsignalized.net.xml.gz", "demand.csv")},
            },
            "license": LICENSE,
            "attribution": ATTRIBUTION,
            "defaults": dict(DEFAULTS),
            "demand_summary": {
                "routes": len(routes), "vehicles_in_source": n_veh, "period_s": period,
                "total_rate_veh_per_s": demand.total_rate, "origins": origins, "destinations": dests,
            },
            "checks": {k: v for k, v in checks.items() if k not in ("controlled", "traffic_light_ids")},
            "known_defects": defects,
        }
        (tmp / "scenario.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        (tmp / "README.md").write_text(render_readme(meta), encoding="utf-8")
    log(f"[colorado] wrote {out_dir} in {time.perf_counter() - t0:.1f} s")
    return meta


def verify(src_net: Path, sig_path: Path, uns_path: Path, demand: DemandTable) -> dict:
    """The importer's checks of both variants against the reference (junction and edge ids,
    connections, programs, every route in both), and Colorado's: exactly 18 signals.
    Raise RuntimeError listing the problems."""
    def eighteen(ref) -> list[str]:
        n = len(tls_junctions(ref))
        return [] if n == 18 else [f"reference net has {n} traffic_light junctions, expected 18"]

    return importer_verify(src_net, sig_path, uns_path, demand, label="Colorado scenario", extra_problems=eighteen)


def analyse_tls(sig_path: Path, src_net: Path) -> dict:
    """The signal-plan checks reported in the README (on the shipped signalized net; the
    reference net gives the same answer because connections and programs are equal)."""
    t = read_net_tables(sig_path)
    t_ref = read_net_tables(src_net)
    gg = green_foe_pairs(t, "G")
    gg_ref = green_foe_pairs(t_ref, "G")
    unresolved = [p for p in green_foe_pairs(t, "Gg") if not any(p["yield_per_response"])]
    junction = next(iter({link.junction for links in t.links[DEFECT_TL].values() for link in links}))
    yellow = min((d for d, s in t.programs[DEFECT_TL] if "y" in s), default=0.0)
    groups: dict[tuple, dict] = {}
    for h in foe_handover(t, DEFECT_TL):
        if h["intergreen_s"] > yellow:
            continue
        g = groups.setdefault((h["from_phase"], h["to_phase"]), {
            "from_phase": h["from_phase"], "to_phase": h["to_phase"], "intergreen_s": h["intergreen_s"],
            "leaving_links": set(), "released_links": set(), "pairs": 0, "longest_leaving_path_m": 0.0})
        g["intergreen_s"] = min(g["intergreen_s"], h["intergreen_s"])
        g["leaving_links"].add(h["links"][0])
        g["released_links"].add(h["links"][1])
        g["pairs"] += 1
        g["longest_leaving_path_m"] = max(g["longest_leaving_path_m"], h["internal_length_m"][0])
    handovers = [dict(g, leaving_links=sorted(g["leaving_links"]), released_links=sorted(g["released_links"]))
                 for _, g in sorted(groups.items())]
    observed = [h for h in foe_handover(t, DEFECT_TL) if h["links"] == OBSERVED_COLLISION_LINKS]
    return {
        "check": ("pairs of links that are foes (junction foes matrix) and both 'G' in the same phase of the tl "
                  "state string; also pairs green (G or g) together that are foes with neither yielding per "
                  "the response matrix"),
        "G_G_foe_pairs": gg,
        "G_G_foe_pairs_in_reference_net": len(gg_ref),
        "green_foe_pairs_without_yield": unresolved,
        "J0": {
            "tl": DEFECT_TL, "junction": junction,
            "G_G_foe_pairs": [p for p in gg if p["tl"] == DEFECT_TL],
            "phases": [{"duration_s": d, "state": s} for d, s in t.programs[DEFECT_TL]],
            "foe_handovers_with_yellow_only": handovers,
            "observed_collision_pair": observed,
        },
    }


# --------------------------------------------------------------------------------------
# README
# --------------------------------------------------------------------------------------


def render_readme(meta: dict) -> str:
    prov, chk, dm, kd = meta["provenance"], meta["checks"], meta["demand_summary"], meta["known_defects"]
    j0 = kd["J0"]
    src_net, src_rou = prov["sources"][SOURCE_NET], prov["sources"][SOURCE_ROUTES]
    L = []
    add = L.append
    add("# Colorado Springs scenario\n")
    add("Generated by `python -m narl_highway.scenarios.build_colorado --source <reference data>`; do not edit "
        "by hand (rerun the builder). Machine-readable provenance and checks are in `scenario.json`.\n")
    add("## Attribution and license\n")
    add(f"{meta['attribution']}. {meta['license']}\n")
    add("## Sources\n")
    add(f"- `{SOURCE_NET}` (sha256 `{src_net['sha256']}`, {src_net['bytes']:,} bytes): Colorado Springs, CO "
        "arterial network converted from OpenStreetMap and edited with SUMO netedit 1.18 (net version 1.16), "
        "UTM zone 13. A copy of the network the paper authors' group used.")
    add(f"- `{SOURCE_ROUTES}` (sha256 `{src_rou['sha256']}`, {src_rou['bytes']:,} bytes): "
        f"{src_rou['vehicles']:,} routed vehicles (ids 0..{src_rou['vehicles'] - 1}; the file name says 3333) "
        f"departing in [0, {src_rou['period_s']:g}) s, routed with SUMO duarouter 1.21.\n")
    add("## Files and what was changed\n")
    add(f"Built with {prov['sumo_version']}.\n")
    add("- `signalized.net.xml.gz` (HV-Signalized baseline: pre-timed signals). Every `tlLogic` of the "
        f"reference net was made pre-timed: {chk['programs_made_static']} of {chk['tls_programs']} programs had "
        "`type=\"actuated\"` and were set to `type=\"static\"` (the other "
        f"{chk['tls_programs'] - chk['programs_made_static']} were static already). The phase "
        "durations are kept exactly as given (for an actuated program they are the initial durations); the "
        f"`minDur`/`maxDur` attributes were removed from {chk['phases_minDur_maxDur_dropped']} phases because a "
        "static program does not use them. The edit is textual (tlLogic and phase tags only); the result was "
        "then passed through `" + prov["commands"][1] + "`, which re-checks it and writes it with the same "
        "SUMO version as the unsignalized variant. (`--tls.default-type static` would not do this: it does not "
        "convert loaded programs.)")
    add("- `unsignalized.net.xml.gz` (HV-Unsignalized baseline): `" + prov["commands"][2] + "` on the "
        "unmodified reference net. The traffic lights are discarded, so right-of-way at the former signalized "
        "junctions comes from the priority rules (junction type "
        f"`{sorted(set(chk['unsignalized_junction_types'].values()))[0]}`). This is deliberately not the "
        "switched-off (\"off\") program, under which every stream yields.")
    add("- Both nets keep the reference's edge ids, junction ids and lane-to-lane connections (checked by the "
        "builder), so the route edges stay valid and the junction ids need no mapping. netconvert drops "
        f"{len(chk['isolated_nodes_dropped_by_netconvert'])} isolated nodes without any edge "
        f"({', '.join(chk['isolated_nodes_dropped_by_netconvert'])}); internal lanes and internal junctions "
        "are recomputed by netconvert 1.28 (their ids can differ from the reference).")
    add(f"- `demand.csv`: one row per distinct route (edge list) of the route file, {dm['routes']} routes with "
        f"ids `r000`..`r{dm['routes'] - 1:03d}` in order of first appearance, rate = vehicle count / "
        f"{dm['period_s']:g} s; total {dm['total_rate_veh_per_s']:.3f} veh/s "
        f"({dm['total_rate_veh_per_s'] * 3600:,.0f} veh/h) from {len(dm['origins'])} origin edges to "
        f"{len(dm['destinations'])} destination edges. A seeded generator turns it into departures of any "
        "duration (`narl_highway.demand.generate_departures`).")
    add("- Both gz files are reproducible byte for byte: the time stamp in the XML header comment is removed "
        "and gzip is written with mtime 0.\n")
    add("## Controlled intersections: 18 here, 17 in the paper\n")
    add("`controlled` in `scenario.json` lists every junction of `type=\"traffic_light\"` in the reference net: "
        f"{len(meta['controlled'])} junctions. The net also has exactly {chk['tls_programs']} `tlLogic` "
        "programs, and each program controls exactly one of those junctions (several programs carry a joined "
        "id such as `joinedS_...` or `GS_...`, and the program `J0` controls junction "
        f"`{j0['junction']}`; `traffic_light_ids` in `scenario.json` maps junction -> program). Every one of "
        "the 18 is crossed by some demand route, and no two of them lie closer than about 360 m, so none is "
        "an obvious double count of one intersection. The paper's 17 cannot be reproduced from these files; "
        "we keep all 18 and count intersections as signalized junctions of the reference net.\n")
    add("## Known data defect: signal program `J0`\n")
    add(f"Program `J0` controls junction `{j0['junction']}`. Its phases (duration s: state):\n")
    for i, ph in enumerate(j0["phases"]):
        add(f"    {i}: {ph['duration_s']:>4g}  {ph['state']}")
    add("")
    add("What the builder checks, on the shipped signalized net (state string against the junction's `foes` "
        "and `response` matrices):\n")
    add(f"- Two links that are foes and both `G` in the same phase: **none at `J0`**. Over the whole net there "
        f"{'is' if len(kd['G_G_foe_pairs']) == 1 else 'are'} {len(kd['G_G_foe_pairs'])} such "
        f"pair{'' if len(kd['G_G_foe_pairs']) == 1 else 's'} (the reference net gives "
        f"{kd['G_G_foe_pairs_in_reference_net']}):")
    for p in kd["G_G_foe_pairs"]:
        add(f"  - tl `{p['tl']}` (junction `{p['junction']}`), phase {p['phase']} ({p['duration_s']:g} s, "
            f"`{p['state']}`), links {p['links'][0]} and {p['links'][1]}: `{p['movements'][0]}` and "
            f"`{p['movements'][1]}`; the response matrix says link {p['links'][1] if p['yield_per_response'][1] else p['links'][0]} "
            "should yield, but a vehicle with a `G` does not yield, so both streams enter together: SUMO lets them "
            "in, and so does the light engine (engine revision 7); their crossings count as conflicts "
            "(HV-Signalized, seed 0, demand x1: all 14 of SUMO's hard collisions and 38 of the light engine's 41 "
            "are at this junction; `docs/fidelity.md` at the top of the repository).")
    add(f"- Links green together (`G` or `g`) that are foes while neither yields per the response matrix: "
        f"{len(kd['green_foe_pairs_without_yield'])} in the whole net. At `J0` every foe pair that is green "
        "together is a `G`/`g` pair in which the `g` stream yields.")
    hv = j0["foe_handovers_with_yellow_only"]
    add("- What the state string does show at `J0`: every change of phase hands right of way from foe streams "
        "to foe streams with the yellow time alone as intergreen (no all-red time):")
    for g in hv:
        add(f"  - phase {g['from_phase']} -> {g['to_phase']}: intergreen {g['intergreen_s']:g} s, links "
            f"{', '.join(map(str, g['leaving_links']))} stop, foe links {', '.join(map(str, g['released_links']))} "
            f"start ({g['pairs']} foe pairs; the longest path inside the junction of a stopping link is "
            f"{g['longest_leaving_path_m']:g} m).")
    for h in j0["observed_collision_pair"]:
        add(f"  - Among them: link {h['links'][0]} `{h['movements'][0]}` (protected left, path "
            f"{h['internal_length_m'][0]:g} m inside the junction) is green in phase {h['from_phase']} only; "
            f"{h['intergreen_s']:g} s later, in phase {h['to_phase']}, its foe link {h['links'][1]} "
            f"`{h['movements'][1]}` is released as `{h['states_at_release'][1]}`"
            f"{', and per the response matrix it must yield to link ' + str(h['links'][0]) if h['b_yields_to_a_per_response'] else ''}.")
    add("")
    add("Observed in SUMO (not recomputed by the builder): running the reference route file on the shipped "
        "signalized net with `sumo -n signalized.net.xml.gz "
        "-r colorado_1000s_3333v.rou.xml --collision.check-junctions true --collision.action warn --seed 1 "
        "--end 1500` (SUMO 1.28, default car-following) gives 4 junction collisions, all of a vehicle on "
        "internal lane `:" + j0["junction"] + "_8_0` (link 8, the permissive left, `g` in phase 4) running into "
        "a vehicle still on `:" + j0["junction"] + "_4_0` (link 4, the protected left of phase 2). The "
        "unsignalized net gives none; the original (actuated) reference net gives 4 collisions on the same "
        "internal lane `_8_0`. So the conflict at `J0` is a clearance problem (a stream released while "
        "foe vehicles that entered on the previous green are still inside, with no all-red time, and SUMO's "
        "permissive `g` not protecting them), not two foe `G` streams in one phase: the `G`/`G` state-string "
        "check above does not flag it. An earlier feasibility run (IDM, other departures) saw 17 collisions at "
        "one internal lane. The programs are shipped as given (only made static); a fix of the plan "
        "(for example an all-red interval after phase 3) would be a documented scenario change.\n")
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", type=Path, required=True, help=f"folder with {SOURCE_NET} and {SOURCE_ROUTES}")
    ap.add_argument("--out", type=Path, default=BUILTIN_DIR / "colorado_springs", help="scenario folder to write")
    ap.add_argument("--period", type=float, default=SOURCE_PERIOD_S, help="seconds the route file covers (rate = count / period)")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    meta = build(args.source, args.out, period=args.period, verbose=not args.quiet)
    print(json.dumps({"out": str(args.out), "routes": meta["demand_summary"]["routes"],
                      "total_rate_veh_per_s": meta["demand_summary"]["total_rate_veh_per_s"],
                      "controlled": len(meta["controlled"])}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
