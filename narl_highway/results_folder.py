"""Resumable results folders: what their rows depend on, recorded and checked.

``narl evaluate`` and ``narl validate`` append one run at a time to a CSV and skip the
runs already there when started again. That is only right if those runs were made under
the same conditions: ``settings.json`` beside the CSV records them (with the sha256 of
every checkpoint used and the engine's rule revision), and resuming under other ones is
an error that names what differs, never a table mixing two versions.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import warnings
from pathlib import Path
from typing import Callable, Mapping, Sequence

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
#: 8: vehicles leaving a junction follow their merge leaders (no more overlaps on merges).
#: 9: conflicts are timed (a foe counts only if still at the crossing when the vehicle could reach it).
#: 10: SUMO backend: a Go releases an RV's hold that its Stop carried over a small junction (the light engine is unchanged).
#: 11: SUMO's junction mechanism is the default (foe visibility, lane changes past a waiting
#: vehicle, the follow leave speed, impatience, foes held until they leave their link's
#: first internal lane, standing requests; REVISION_10_JUNCTION_RULES restores the old); a
#: vehicle queued behind one halted at its wait point is no merge leader; a lane change
#: judges the vehicles about to enter the lane from upstream as followers too.
ENGINE_REVISION = 11
#: the last revision that changed what the SUMO backend measures: SUMO rows made on it or
#: later are this backend's (revision 11 changed the light engine only)
SUMO_BACKEND_REVISION = 10


def same_backend_revision(revision, backend: str) -> bool:
    """Were rows of ``backend`` made on ``revision`` measured as this revision measures
    them? The light engine's rows only on this revision, SUMO's since the SUMO backend last
    changed."""
    if revision == ENGINE_REVISION:
        return True
    return backend == "sumo" and isinstance(revision, int) and SUMO_BACKEND_REVISION <= revision <= ENGINE_REVISION


def checkpoint_digests(checkpoints: Mapping[str, str]) -> dict[str, str]:
    return {m: hashlib.sha256(Path(p).read_bytes()).hexdigest() for m, p in sorted(checkpoints.items())}


def plugin_digests(plugins: Mapping[str, str]) -> dict[str, str]:
    """name -> "SPEC sha256:..." of each plug-in's file (its module's, for module:attr; a
    checkpoint's for x.pt): a plug-in edited between two calls must not resume into the
    same table."""
    import importlib

    out = {}
    for m, spec in sorted(plugins.items()):
        where = spec.rsplit(":", 1)[0] if ":" in spec else spec
        path = Path(where) if Path(where).is_file() else None
        if path is None and ":" in spec:
            try:
                path = Path(importlib.import_module(where).__file__ or "")
            except (ImportError, TypeError):
                path = None
        digest = hashlib.sha256(path.read_bytes()).hexdigest() if path is not None and path.is_file() else ""
        out[m] = f"{spec} sha256:{digest}"
    return out


def folder_settings(folder: str | Path) -> dict:
    """The ``settings.json`` of a results folder (evaluate, sweep, tune)."""
    path = Path(folder) / "settings.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: no settings.json there (not a results folder of evaluate, sweep or tune)")
    return json.loads(path.read_text())


def check_settings(out: str | Path, settings: Mapping, results: str = "results.csv",
                   defaults: Mapping | None = None) -> None:
    """Refuse to resume ``out`` if its rows were made under other ``settings``; record ours.

    ``settings["checkpoints"]`` (method -> sha256) may gain methods between calls; a method
    whose checkpoint changed is a difference. ``defaults``: the value a setting had in a
    folder whose settings.json predates it (so old folders resume under the default)."""
    out = Path(out)
    path = out / "settings.json"
    mine = {**settings, "engine_revision": ENGINE_REVISION}
    mine["checkpoints"] = dict(settings.get("checkpoints", {}))
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path} is not valid JSON ({exc}); it records what the results beside it were made "
                             "with: use another --out-dir, or delete the folder to start over") from None
        if not isinstance(old, dict):
            raise ValueError(f"{path} should hold a JSON object, got {type(old).__name__}; "
                             "use another --out-dir, or delete the folder to start over")
        defaults = defaults or {}
        diff = [k for k in mine if k != "checkpoints" and old.get(k, defaults.get(k)) != mine[k]]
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


class IncompleteRowWarning(UserWarning):
    """A results CSV ended in a cut line; the row was dropped and its run is made again."""


def read_results_csv(path: str | Path, required: Sequence[str], parse: Callable[[dict], None]) -> list[dict]:
    """The rows of a results CSV (``[]`` if there is none yet), each passed through ``parse``
    (which converts its cells in place).

    The writers end every row with a newline and replace the file atomically, so a last
    line without one was cut (a copy or a disk that filled up): it is dropped with an
    :class:`IncompleteRowWarning` and its run is made again, since resuming is the point.
    Anything else that does not parse is a ``ValueError`` naming the file and the line."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text CSV ({exc}); use another --out-dir, or delete it to start over") from None
    if text and not text.endswith("\n"):
        cut = text.count("\n") + 1
        text = text[:text.rfind("\n") + 1]
        warnings.warn(f"{path}: line {cut} is incomplete (the file was cut off); dropped it, "
                      "its run is made again", IncompleteRowWarning, stacklevel=2)
    if not text:
        return []
    reader = csv.DictReader(io.StringIO(text, newline=""))
    missing = [c for c in required if c not in (reader.fieldnames or ())]
    if missing:
        raise ValueError(f"{path}: not a results file of this command (no column {', '.join(missing)}); "
                         "use another --out-dir, or delete it to start over")
    rows = []
    for row in reader:
        line = reader.line_num
        if None in row or any(v is None for v in row.values()):
            raise ValueError(f"{path}: line {line} does not have one cell per column of the header; the file is "
                             "corrupt: delete that line to re-run its run")
        try:
            parse(row)
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"{path}: line {line} does not parse ({type(exc).__name__}: {exc}); the file is corrupt: "
                             "delete that line to re-run its run") from None
        rows.append(row)
    return rows
