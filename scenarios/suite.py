"""The scenario suite: real networks the project was not built on, and generated ones.

- **Real** (:data:`REAL`): the RESCO benchmark networks as shipped in the sumo-rl
  repository, each with its source, commit, sha256 and licence. Those whose licence
  allows sharing an adaptation are committed, imported, under ``scenarios/suite/<name>/``
  (the ``committed`` flag); the others (CC BY-NC-ND: no adaptations may be shared) are
  listed with their provenance only: rebuild them yourself with
  ``python -m narl_highway.scenarios.suite import-real SUMO_RL_CHECKOUT OUT`` (needs the
  files; nothing is downloaded).
- **Generated** (:data:`GENERATED`): netgenerate nets with seeded randomTrips demand,
  built at first use into the cache (``~/.cache/narl_highway/scenarios/<name>``) through
  :func:`narl_highway.scenarios.importer.import_scenario`, as ``grid-RxC`` is.
  :func:`ensure_generated` returns the folder; ``load_scenario("spider-4x3")`` calls it.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SUITE_DIR: Path = Path(__file__).resolve().parent / "suite"
BUILDER_VERSION = 1

_SUMO_RL = {"repository": "https://github.com/LucasAlegre/sumo-rl",
            "commit": "41e4c63eb4652c27ec18bc553048bb251f01cddf"}
_INTAS = ("InTAS, the Ingolstadt Traffic Scenario (Lobo et al., 2020, https://github.com/silaslobo/InTAS), "
          "cut by RESCO (Ault & Sharon, NeurIPS 2021 Datasets and Benchmarks, https://github.com/Pi-Star-Lab/RESCO), "
          "as shipped in sumo-rl")
_TAPAS = ("TAPASCologne (DLR, https://sumo.dlr.de/docs/Data/Scenarios/TAPASCologne.html), cut by RESCO "
          "(Ault & Sharon, NeurIPS 2021 Datasets and Benchmarks, https://github.com/Pi-Star-Lab/RESCO), "
          "as shipped in sumo-rl")
_RESCO = "RESCO (https://github.com/Pi-Star-Lab/RESCO), as shipped in sumo-rl"
GPL3 = "GPL-3.0 (the folder's LICENSE, copied from sumo-rl's RESCO/ingolstadt*/LICENSE)"
CC_NC_SA = ("CC BY-NC-SA 3.0 Unported (https://creativecommons.org/licenses/by-nc-sa/3.0/; sumo-rl's "
            "RESCO/cologne*/'Creative Commons Legal Code.pdf'): non-commercial use only, adaptations under the same licence")
CC_NC_ND = ("CC BY-NC-ND 4.0 (https://creativecommons.org/licenses/by-nc-nd/4.0/; sumo-rl's RESCO/<net>/"
            "'Creative Commons — Attribution-NonCommercial-NoDerivatives 4.0 International — CC BY-NC-ND 4.0.pdf')")

#: name -> source files (path in sumo-rl at _SUMO_RL's commit -> sha256), licence, whether committed
REAL: dict[str, dict] = {
    "ingolstadt1": {"source": _INTAS, "licence": GPL3, "committed": True, "files": {
        "sumo_rl/nets/RESCO/ingolstadt1/ingolstadt1.net.xml": "b34c625361d076efe612ba325e3ebdbdedde65a9a0101513672a5b03a3999a66",
        "sumo_rl/nets/RESCO/ingolstadt1/ingolstadt1.rou.xml": "c165df16d4cb378b67818fc382b28e1b25f71f330ab67bf6c4b0c1c5c3574cef"}},
    "ingolstadt7": {"pre_roundtrip": True, "source": _INTAS, "licence": GPL3, "committed": True, "files": {
        "sumo_rl/nets/RESCO/ingolstadt7/ingolstadt7.net.xml": "cdf9181fc9b8b5fddf376ea0625b3aa702efe9399206906be8c34694652e73ba",
        "sumo_rl/nets/RESCO/ingolstadt7/ingolstadt7.rou.xml": "52ac3ded77a2fc910c41a7601afc7d67a38d724305a2b33d7f629d715fd21bf7"}},
    # committed False: the import fails (3 joined clusters stay traffic lights when the signals are
    # discarded, even after a round trip); 1.9 MB
    "ingolstadt21": {"source": _INTAS, "licence": GPL3, "committed": False, "not_shipped": "import fails", "files": {
        "sumo_rl/nets/RESCO/ingolstadt21/ingolstadt21.net.xml": "a8eeab1feebf9e687f91aa16eeab283024e835012cce8a447a036b3f51d3e75b",
        "sumo_rl/nets/RESCO/ingolstadt21/ingolstadt21.rou.xml": "58b943952914e799e55ed87e4fc27116bb638a208d8d114bfa237db13b933c97"}},
    "cologne1": {"source": _TAPAS, "licence": CC_NC_SA, "committed": True, "files": {
        "sumo_rl/nets/RESCO/cologne1/cologne1.net.xml": "25b44c0450c8d8e1d13ae5c11e38ef8e55719c98eb76f861ca26f82e044524b5",
        "sumo_rl/nets/RESCO/cologne1/cologne1.rou.xml": "7a3be6818a25b8c2bf48340eeead3e3dd26ed58683cdecd2b42ad3296a9d5eb7"}},
    "cologne3": {"pre_roundtrip": True, "source": _TAPAS, "licence": CC_NC_SA, "committed": True, "files": {
        "sumo_rl/nets/RESCO/cologne3/cologne3.net.xml": "1cf9abd8268d13cc7a87862ab3da45abf1763047c4a64919247d4bb7ec8b3c41",
        "sumo_rl/nets/RESCO/cologne3/cologne3.rou.xml": "4ef689311fd16f7ca667c1bd38acf8ded34b4e0a426c11c796d6a82ffe4e4951"}},
    "cologne8": {"source": _TAPAS, "licence": CC_NC_SA, "committed": True, "files": {
        "sumo_rl/nets/RESCO/cologne8/cologne8.net.xml": "51194519fd4d69726612d38b44606637c31389b86079f909139ba8f1aaffd2a8",
        "sumo_rl/nets/RESCO/cologne8/cologne8.rou.xml": "25cab1cc0d98d91bc12176743b57bc9710cd18d712f46c221b54131ee35ca646"}},
    "arterial4x4": {"source": _RESCO, "licence": CC_NC_ND, "committed": False, "not_shipped": "licence: no derivatives", "files": {
        "sumo_rl/nets/RESCO/arterial4x4/arterial4x4.net.xml": "9363b8f845ce9b56ec1f8e4061cc8e2f18a36acb05fb22207804140d47fa1a82",
        "sumo_rl/nets/RESCO/arterial4x4/arterial4x4_1.rou.xml": "6463778ca58feb7dce6073591c380ff4cd5f8a0a09e05049aa08d53fc6f96839"}},
    "grid4x4": {"source": _RESCO, "licence": CC_NC_ND, "committed": False, "not_shipped": "licence: no derivatives", "files": {
        "sumo_rl/nets/RESCO/grid4x4/grid4x4.net.xml": "0af71d655e4d0c0e2f0a39883b60a1f95d662e930794a9c76bf961402608869d",
        "sumo_rl/nets/RESCO/grid4x4/grid4x4_1.rou.xml": "2350dce7e086b8dd27b94c772a4ff883c04c8232c1248c4b889d7c466f4127cc"}},
}

#: name -> netgenerate arguments, randomTrips arguments, --controlled rule, one-line description
GENERATED: dict[str, dict] = {
    "spider-4x3": {
        "netgenerate": ["--spider", "--spider.arm-number", "4", "--spider.circle-number", "3",
                        "--spider.space-radius", "150", "--spider.omit-center", "false",
                        "--default.lanenumber", "1", "--default.speed", "13.89",
                        "--default-junction-type", "traffic_light", "--tls.default-type", "static"],
        "trips": ["--begin", "0", "--end", "1800", "--period", "4", "--fringe-factor", "10", "--min-distance", "300"],
        "controlled": None,
        "description": "netgenerate spider net, 4 arms x 3 circles 150 m apart, signals at every junction"},
    "random-40": {
        "netgenerate": ["--rand", "--rand.iterations", "40", "--rand.min-distance", "120", "--rand.max-distance", "250",
                        "--default.lanenumber", "1", "--default.speed", "13.89", "--default-junction-type", "priority"],
        "trips": ["--begin", "0", "--end", "1800", "--period", "5", "--fringe-factor", "5", "--min-distance", "250"],
        "controlled": "all-priority",
        "description": "netgenerate random net (40 iterations), priority junctions, no signals"},
    "grid-3x3-rbl": {
        "netgenerate": ["--grid", "--grid.number", "3", "--grid.length", "150", "--grid.attach-length", "150",
                        "--default.lanenumber", "1", "--default.speed", "13.89",
                        "--default-junction-type", "right_before_left"],
        "trips": ["--begin", "0", "--end", "1800", "--period", "4", "--fringe-factor", "10", "--min-distance", "300"],
        "controlled": "all-priority",
        "description": "netgenerate 3x3 grid with right-before-left junctions, no signals"},
}
SEED = 42


def committed_names() -> list[str]:
    """The suite folders shipped under ``scenarios/suite`` (those with a scenario.json)."""
    return sorted(p.parent.name for p in SUITE_DIR.glob("*/scenario.json"))


def suite_folder(name: str) -> Path | None:
    folder = SUITE_DIR / name
    return folder if (folder / "scenario.json").is_file() else None


def _cache_ok(folder: Path, name: str) -> bool:
    try:
        meta = json.loads((folder / "scenario.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    info = meta.get("suite", {})
    if info.get("builder_version") != BUILDER_VERSION or info.get("name") != name or info.get("recipe") != GENERATED[name]:
        return False
    return all((folder / meta.get(k, "")).is_file() for k in ("signalized_net", "unsignalized_net", "demand"))


def ensure_generated(name: str, cache_dir: str | Path | None = None) -> Path:
    """Folder of the generated scenario ``name``, built at first use and cached."""
    from . import default_cache_dir

    if name not in GENERATED:
        raise ValueError(f"unknown generated scenario {name!r}; known: {', '.join(GENERATED)}")
    target = (Path(cache_dir) if cache_dir is not None else default_cache_dir()) / name
    if _cache_ok(target, name):
        return target
    try:
        return build_generated(name, target)
    except OSError:
        if _cache_ok(target, name):  # a concurrent builder renamed its folder into place first
            return target
        raise


def random_trips_script() -> Path:
    """SUMO's tools/randomTrips.py from the installed eclipse-sumo (or $SUMO_HOME)."""
    import os

    homes = [os.environ.get("SUMO_HOME")]
    try:
        import sumo  # type: ignore

        homes.append(sumo.SUMO_HOME)
    except Exception:  # pragma: no cover - depends on the installation
        pass
    for home in homes:
        if home and (Path(home) / "tools" / "randomTrips.py").is_file():
            return Path(home) / "tools" / "randomTrips.py"
    raise FileNotFoundError("SUMO's tools/randomTrips.py not found: install eclipse-sumo (pip install \"narl_highway[sumo]\")")


def build_generated(name: str, out: str | Path) -> Path:
    """Build the generated scenario ``name`` into ``out`` (replaced atomically); return ``out``."""
    from ._tools import replace_dir_atomically, run_tool
    from .importer import import_scenario

    recipe = GENERATED[name]
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f"narl-suite-{name}-"))
    try:
        net = work / f"{name}.net.xml"
        run_tool(["netgenerate", *recipe["netgenerate"], "--seed", str(SEED), "--no-turnarounds", "true",
                  "-o", net.name], cwd=work)
        trips = work / f"{name}.trips.xml"
        # randomTrips stamps no time in its output; its seed makes the trips reproducible
        subprocess.run([sys.executable, str(random_trips_script()), "-n", net.name, "-o", trips.name,
                        "--seed", str(SEED), *recipe["trips"]], cwd=work, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        staged = work / "scenario"
        import_scenario(net, [trips], staged, controlled=recipe["controlled"], name=name,
                        licence="generated by SUMO's netgenerate and randomTrips.py (no third-party data)",
                        command=f"narl_highway.scenarios.suite.build_generated({name!r})")
        meta_path = staged / "scenario.json"
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        meta["description"] = f"{recipe['description']}; " + meta["description"]
        meta["suite"] = {"builder_version": BUILDER_VERSION, "name": name, "recipe": recipe, "seed": SEED}
        meta_path.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        shutil.rmtree(tmp)
        shutil.copytree(staged, tmp)
        replace_dir_atomically(tmp, out)
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(f"randomTrips.py failed for {name}: {exc.stderr[-2000:]}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def import_real(name: str, checkout: str | Path, out: str | Path, force: bool = False) -> dict:
    """Import the real network ``name`` from a sumo-rl checkout (files checked by sha256)."""
    from ._tools import sha256_file
    from .importer import import_scenario

    from ._tools import run_tool

    entry = REAL[name]
    paths = [Path(checkout) / p for p in entry["files"]]
    for p, (rel, digest) in zip(paths, entry["files"].items()):
        if sha256_file(p) != digest:
            raise ValueError(f"{p}: sha256 differs from the recorded {digest} (sumo-rl {_SUMO_RL['commit']}:{rel})")
    with tempfile.TemporaryDirectory(prefix="narl-suite-") as work:
        net = paths[0]
        if entry.get("pre_roundtrip"):
            # written by an older netconvert: a plain round trip re-guesses some connections, which the
            # importer's checks (rightly) reject; importing the round-tripped net keeps them equal
            net = Path(work) / paths[0].name
            run_tool(["netconvert", "-s", str(paths[0].resolve()), "-o", net.name], cwd=Path(work))
        meta = import_scenario(net, paths[1:], out, name=name, licence=entry["licence"], force=force,
                               command=f"python -m narl_highway.scenarios.suite import-real SUMO_RL {out} --only {name}")
    meta["provenance"]["origin"] = {"data": entry["source"], **_SUMO_RL, "files": entry["files"],
                                    "pre_roundtrip": "netconvert -s SOURCE -o SOURCE (then imported)" if entry.get("pre_roundtrip") else None}
    meta["attribution"] = entry["source"] + "; converted (signals made static, unsignalized twin, demand table) by narl_highway"
    (Path(out) / "scenario.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    return meta


_SHORT = {GPL3: "GPL-3.0", CC_NC_SA: "CC-BY-NC-SA-3.0", CC_NC_ND: "CC-BY-NC-ND-4.0"}


def _short_source(entry: dict) -> str:
    data = {_INTAS: "InTAS", _TAPAS: "TAPASCologne"}.get(entry.get("source"), "")
    return f"{data + ' via ' if data else ''}RESCO, sumo-rl@{_SUMO_RL['commit'][:10]}"


def entries() -> list[dict]:
    """Every listed scenario: name, kind, where it comes from, licence, folder (None if not built)."""
    from . import default_cache_dir

    rows = []
    for name in committed_names():
        entry = REAL.get(name, {})
        rows.append({"name": name, "kind": "suite (shipped)", "folder": SUITE_DIR / name,
                     "licence": _SHORT.get(entry.get("licence"), ""), "source": _short_source(entry)})
    for name, entry in REAL.items():
        if name not in committed_names():
            rows.append({"name": name, "kind": f"not shipped ({entry.get('not_shipped', 'licence')})", "folder": None,
                         "licence": _SHORT.get(entry["licence"], ""), "source": _short_source(entry)})
    for name, recipe in GENERATED.items():
        folder = default_cache_dir() / name
        rows.append({"name": name, "kind": "generated at first use", "folder": folder if _cache_ok(folder, name) else None,
                     "licence": "generated", "source": recipe["description"]})
    return rows


def _main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m narl_highway.scenarios.suite")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("import-real", help="import the real networks from a sumo-rl checkout")
    r.add_argument("checkout")
    r.add_argument("out", nargs="?", default=str(SUITE_DIR))
    r.add_argument("--only", action="append")
    r.add_argument("--all", action="store_true", help="also those whose licence forbids shipping them")
    args = p.parse_args(argv)
    names = args.only or [n for n, e in REAL.items() if e["committed"] or args.all]
    for name in names:
        import_real(name, args.checkout, Path(args.out) / name, force=True)
        print(f"imported {name}")
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
