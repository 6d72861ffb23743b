"""A partly signalized scenario: some controlled intersections keep their traffic lights.

    narl scenario keep-signals SOURCE --at 1,9,15 --out DIR

writes a scenario folder that is SOURCE with one change: in its unsignalized variant
(where RVs are controlled) the intersections named by ``--at`` keep SOURCE's pre-timed
signals. There the signals run in every junction mode, and RVs drive through them as HVs
do (they are not asked); every other controlled intersection is unsignalized as in
SOURCE. The signalized variant, the demand, the controlled intersections and so the
measurement (waiting, passages at every controlled intersection) are SOURCE's, so the
two scenarios' tables compare row by row.

Why: without signals, the minor approaches of a saturated junction wait for gaps that do
not come at rush hour; elsewhere the RVs beat the signals. Keeping the lights where
they serve the approaches better is a deployment one would make, and a scenario of its
own lets every tool (``simulate``, ``evaluate``, ``train``, ``validate``) run it
unchanged, in both backends.

How: ``netconvert -s SOURCE/signalized.net.xml.gz -n patch.nod.xml`` where the patch
gives every traffic-light junction that is not kept the type it has in SOURCE's
unsignalized net (SUMO's documented way to patch a loaded net). Checked before anything
is written: the patched net keeps SOURCE's edges and lane-to-lane connections; at every
junction that lost its light, the right-of-way matrices (foes, response) equal SOURCE's
unsignalized net's; at every kept one, they and the signal program equal the
signalized net's. Atomic like the importer (a staging folder renamed into place).
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Sequence

from ._tools import read_net, read_net_tables, run_tool, sha256_file, staged_folder, sumo_version, write_normalized_gz

KEEP_SIGNALS_VERSION = 1


class KeepSignalsError(ValueError):
    """A keep-signals request that cannot be built (names the scenario and the junction)."""


def resolve_kept(controlled: Sequence[str], at: str | Sequence[str], where: str) -> list[str]:
    """Junction ids from ``at``: intersection indexes (as ``narl scenario info`` numbers
    them) or junction ids, comma-separated or a list; in ``controlled``'s order."""
    items = [x.strip() for x in (at.split(",") if isinstance(at, str) else at) if str(x).strip()]
    if not items:
        raise KeepSignalsError(f"{where}: --at names no intersection")
    chosen = set()
    for x in items:
        if x in controlled:
            chosen.add(x)
        elif x.isdigit() and int(x) < len(controlled):
            chosen.add(controlled[int(x)])
        else:
            raise KeepSignalsError(f"{where}: {x!r} is neither a controlled junction id nor an intersection index "
                                   f"0..{len(controlled) - 1}")
    return [c for c in controlled if c in chosen]


def _patch_nodes(types: dict[str, str]) -> str:
    from xml.sax.saxutils import quoteattr

    rows = "".join(f"    <node id={quoteattr(j)} type={quoteattr(t)}/>\n" for j, t in sorted(types.items()))
    return f"<nodes>\n{rows}</nodes>\n"


def _check(src_sig, src_uns, new, kept: list[str], dropped: list[str], where: str, sig_path: Path,
           new_path: Path) -> dict:
    """Compare the new unsignalized net with SOURCE's two variants (see the module doc)."""
    from .importer import conn_set

    bad = []
    sig_net, new_net = read_net(sig_path), read_net(new_path)
    if {e.getID() for e in new_net.getEdges()} != {e.getID() for e in sig_net.getEdges()}:
        bad.append("edge ids differ from the signalized source's")
    if conn_set(new_net) != conn_set(sig_net):
        bad.append("lane-to-lane connections differ from the signalized source's")
    for j in dropped:
        if new.junction_types.get(j) != src_uns.junction_types.get(j):
            bad.append(f"{j}: type {new.junction_types.get(j)!r}, unsignalized source {src_uns.junction_types.get(j)!r}")
        elif (new.foes.get(j), new.response.get(j)) != (src_uns.foes.get(j), src_uns.response.get(j)):
            bad.append(f"{j}: right-of-way matrices differ from the unsignalized source's")
    for j in kept:
        if (new.foes.get(j), new.response.get(j)) != (src_sig.foes.get(j), src_sig.response.get(j)):
            bad.append(f"{j}: right-of-way matrices differ from the signalized source's")
    kept_tls = {tl for tl, links in src_sig.links.items() if any(ls[0].junction in kept for ls in links.values())}
    for tl in kept_tls:
        if new.programs.get(tl) != src_sig.programs.get(tl):
            bad.append(f"signal program {tl}: differs from the signalized source's")
    extra = sorted(set(new.programs) - kept_tls)
    if extra:
        bad.append(f"signal programs left at junctions not kept: {extra}")
    if bad:
        raise KeepSignalsError(f"{where}: the patched net does not match its source: " + "; ".join(bad[:6]))
    return {"kept_programs": sorted(kept_tls), "junctions_unsignalized": len(dropped),
            "rule_matrices_checked": len(dropped) + len(kept)}


def _readme(scen, meta: dict) -> str:
    ks = meta["keep_signals"]
    lines = [f"# {meta['name']}", "",
             f"Generated by `{ks['command'] or 'narl scenario keep-signals'}`; do not edit by hand (rerun it).", "",
             f"`{scen.name}` with the signals kept at intersections {', '.join(map(str, ks['kept_intersections']))} "
             f"(indexes as `narl scenario info` numbers them) of its {len(meta['controlled'])} controlled "
             "intersections: in `unsignalized.net.xml.gz` these keep the source's pre-timed programs, and RVs are "
             "asked only at the others. `signalized.net.xml.gz` and `demand.csv` are the source's, byte for byte.",
             "", f"Built with `{ks['netconvert']}` ({ks['sumo']}); the checks and the sha256 of the sources "
             "are under `keep_signals` in scenario.json."]
    if "choice" in ks:
        c = ks["choice"]
        lines += ["", f"The kept set was chosen by the rule of `--at auto`: {c['rule']}. Every set tried:", "",
                  "| kept | waiting s | passages | ins. queue | TTS veh-h | holds | why |", "|---|---|---|---|---|---|---|"]
        for t in c["trace"]:
            lines.append(f"| {','.join(map(str, t['kept'])) or '-'} | {t['mean_waiting']:.2f} | {t['passages']:.0f} | "
                         f"{t['insertion_queue']:.0f} | {t['total_time_spent_h']:.1f} | {'yes' if t.get('holds') else ''} "
                         f"| {t['why']} |")
        s = c["signals"]
        lines += ["", f"HV-Signalized on the same seeds: {s['mean_waiting']:.2f} s, {s['passages']:.0f} passages, "
                  f"queue {s['insertion_queue']:.0f}, {s['total_time_spent_h']:.1f} veh-h."]
    lines += ["", "## Licence", "",
              "The source's: its README is kept beside this one as `SOURCE_README.md` (attribution and licence)."
              if (scen.folder / "README.md").is_file() else f"The source's ({meta.get('license', 'see the source')})."]
    return "\n".join(lines) + "\n"


def keep_signals(source: str | Path, at: str | Sequence[str], out: str | Path, *, force: bool = False,
                 name: str | None = None, command: str | None = None, choice: dict | None = None) -> dict:
    """Write the partly signalized scenario of ``source`` keeping signals ``at`` into
    ``out``; return its ``scenario.json`` content. See the module docstring. ``choice``:
    the trace of :func:`.choose_signals.choose_kept_signals`, recorded in scenario.json."""
    from narl_highway.scenario import load_scenario

    scen = load_scenario(source)
    out = Path(out)
    where = f"keep-signals {scen.name}"
    if scen.metadata.get("unsignalized_junction_ids"):
        raise KeepSignalsError(f"{where}: the source's two variants have different junction ids "
                               "(unsignalized_junction_ids); a partly signalized variant needs the same ids")
    if scen.kept_signals:
        raise KeepSignalsError(f"{where}: the source keeps signals already ({len(scen.kept_signals)}); "
                               "start from the scenario it was made from")
    kept = resolve_kept(list(scen.controlled), at, where)
    if out.exists() and not force:
        raise KeepSignalsError(f"{out} exists: give --force to replace it")
    sig_path, uns_path = scen.net_path("signalized"), scen.net_path("unsignalized")
    src_sig, src_uns = read_net_tables(sig_path), read_net_tables(uns_path)
    signal_junctions = sorted({ls[0].junction for links in src_sig.links.values() for ls in links.values()})
    no_light = [j for j in kept if j not in signal_junctions]
    if no_light:
        raise KeepSignalsError(f"{where}: no traffic light at {no_light} in the signalized net: nothing to keep")
    dropped = [j for j in signal_junctions if j not in kept]
    t0 = time.perf_counter()
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = json.loads(json.dumps(scen.metadata))  # a deep copy
    with staged_folder(out, "narl-keep-signals-") as (tmp, work):
        (work / "patch.nod.xml").write_text(_patch_nodes({j: src_uns.junction_types[j] for j in dropped}),
                                            encoding="utf-8")
        shutil.copyfile(sig_path, work / "signalized.net.xml.gz")
        cmd = ["netconvert", "-s", "signalized.net.xml.gz", "-n", "patch.nod.xml", "-o", "unsignalized.net.xml"]
        run_tool(cmd, work)
        checks = _check(src_sig, src_uns, read_net_tables(work / "unsignalized.net.xml"), kept, dropped, where,
                        sig_path, work / "unsignalized.net.xml")
        write_normalized_gz(work / "unsignalized.net.xml", tmp / "unsignalized.net.xml.gz")
        shutil.copyfile(sig_path, tmp / "signalized.net.xml.gz")
        shutil.copyfile(scen.folder / meta["demand"], tmp / "demand.csv")
        for extra in ("README.md",):  # attribution travels with the data
            if (scen.folder / extra).is_file():
                shutil.copyfile(scen.folder / extra, tmp / f"SOURCE_{extra}")
        idx = [list(scen.controlled).index(j) for j in kept]
        meta.update({
            "name": name or out.name,
            "description": (f"{scen.name} with signals kept at {len(kept)} of its {len(scen.controlled)} controlled "
                            f"intersections ({', '.join(map(str, idx))}); RVs are asked at the other "
                            f"{len(scen.controlled) - len(kept)}. " + scen.description),
            "signalized_net": "signalized.net.xml.gz", "unsignalized_net": "unsignalized.net.xml.gz",
            "demand": "demand.csv", "kept_signals": kept,
        })
        meta["keep_signals"] = {
            "source": scen.name, "source_sha256": {p.name: sha256_file(p) for p in (sig_path, uns_path)},
            "kept_intersections": idx, "command": command, "netconvert": " ".join(cmd),
            "sumo": sumo_version("netconvert"), "version": KEEP_SIGNALS_VERSION, "checks": checks,
            "outputs_sha256": {n: sha256_file(tmp / n) for n in ("signalized.net.xml.gz", "unsignalized.net.xml.gz")},
        }
        if choice is not None:
            meta["keep_signals"]["choice"] = choice
        (tmp / "scenario.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        (tmp / "README.md").write_text(_readme(scen, meta), encoding="utf-8")
    meta["keep_signals"]["seconds"] = round(time.perf_counter() - t0, 1)
    return meta
