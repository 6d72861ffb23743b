"""Resumable results folders: what their rows depend on, recorded and checked.

``narl evaluate`` and ``narl validate`` append one run at a time to a CSV and skip the
runs already there when started again. That is only right if those runs were made under
the same conditions: ``settings.json`` beside the CSV records them (with the sha256 of
every checkpoint used and the engine's rule revision), and resuming under other ones is
an error that names what differs, never a table mixing two versions.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Mapping

from .fileio import atomic_write_text

#: Bumped when the engine's rules change what a run measures (one CHANGELOG.md entry
#: each): results made by an older revision are not resumed into a new table.
#: 2: junction rules close to SUMO's (decisions
#: for several lines ahead, wait points inside junctions, strategic lane choice). 3: a
#: yielding vehicle must clear the whole link part it decides for (SUMO blockedByFoe).
#: 4: SUMO backend: a Stop sent twice no longer leaves a second hold behind the Go.
#: 5: an RV held inside a small uncontrolled junction of its zone is still asked.
#: 6: lane choice follows every connection (lanes that fork) and looks 300 m ahead.
#: 7: two foe links with a major green at once do not hold each other (SUMO's G).
ENGINE_REVISION = 7


def checkpoint_digests(checkpoints: Mapping[str, str]) -> dict[str, str]:
    return {m: hashlib.sha256(Path(p).read_bytes()).hexdigest() for m, p in sorted(checkpoints.items())}


def check_settings(out: str | Path, settings: Mapping, results: str = "results.csv") -> None:
    """Refuse to resume ``out`` if its rows were made under other ``settings``; record ours.

    ``settings["checkpoints"]`` (method -> sha256) may gain methods between calls; a method
    whose checkpoint changed is a difference."""
    out = Path(out)
    path = out / "settings.json"
    mine = {**settings, "engine_revision": ENGINE_REVISION}
    mine["checkpoints"] = dict(settings.get("checkpoints", {}))
    if path.exists():
        old = json.loads(path.read_text())
        diff = [k for k in mine if k != "checkpoints" and old.get(k) != mine[k]]
        diff += [f"checkpoint {m}" for m, h in mine["checkpoints"].items() if old.get("checkpoints", {}).get(m, h) != h]
        if diff:
            raise ValueError(f"{out} holds results made with other settings ({', '.join(diff)}); "
                             "use another --out-dir, or delete it to start over")
        mine["checkpoints"] = {**old.get("checkpoints", {}), **mine["checkpoints"]}
    elif (out / results).exists():
        raise ValueError(f"{out / results} has no settings.json (written by an older version): "
                         "use another --out-dir, or delete it to start over")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(mine, indent=1, sort_keys=True))
