"""The ``narl`` command line (typer)."""
from __future__ import annotations

import math
import shlex
import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="narl_highway: mixed human/robot traffic on city networks.")
scenario_app = typer.Typer(no_args_is_help=True, help="Inspect scenarios.")
app.add_typer(scenario_app, name="scenario")
console = Console()


def _fail(msg: str) -> None:
    console.print(f"[bold red]error:[/] {escape(msg)}")  # escaped: a message's [...] is text, not markup
    raise typer.Exit(2)


def _checkpoint_options(items: list[str]) -> dict[str, str]:
    """``--checkpoint METHOD=PATH`` options, or a clear error."""
    from .controllers import parse_checkpoint_options

    try:
        return parse_checkpoint_options(items)
    except ValueError as exc:
        _fail(str(exc))


def _check_numbers(**options: Optional[float]) -> None:
    """Refuse NaN, infinite or negative values of float options (``--warmup nan`` would
    otherwise pass every comparison unnoticed); None means not given. Options that must also
    be > 0 or in a range are checked further where they are used."""
    for name, value in options.items():
        if value is not None and not (math.isfinite(value) and value >= 0):
            _fail(f"--{name.replace('_', '-')} must be a finite number >= 0, got {value!r}")


@contextmanager
def _warnings_as_lines():
    """The library's warnings (a dropped incomplete results row) as one 'warning:' line each."""
    from rich.markup import escape

    from .results_folder import IncompleteRowWarning

    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, IncompleteRowWarning):
            console.print(f"[bold yellow]warning:[/] {escape(str(message))}")
        else:
            previous(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = previous


def _int_list(text: str, option: str) -> list[int]:
    """``1,2,3`` as integers, or a clear error naming the option."""
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        out = []
    if not out:
        _fail(f"{option} must be comma-separated integers, got {text!r}")
    return out


def _need(extra: str, what: str) -> None:
    """A clear error before any work when an optional dependency of ``what`` is missing."""
    from .extras import MissingExtraError, check_extra

    try:
        check_extra(extra, what)
    except MissingExtraError as exc:
        _fail(str(exc))


def _load(name: str):
    from .network.netxml import NetworkError
    from .network.routes import RouteError
    from .scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(name)
        sc.validate()
        return sc
    except (ScenarioError, NetworkError, RouteError, FileNotFoundError, ValueError) as exc:
        _fail(str(exc))


CONTROLLER_HELP = ("hv_signalized | hv_unsignalized | always_go | fcfs | module:attr | path/to/file.py:Name | "
                   "checkpoint.pt (a plug-in answers the RVs: see narl_highway.controllers)")


def _resolve(spec: str, name: str | None = None):
    """A controller spec resolved (narl_highway.controllers.resolve_controller), or a clear error."""
    from .controllers import resolve_controller

    try:
        return resolve_controller(spec, name=name)
    except (ValueError, FileNotFoundError) as exc:
        _fail(str(exc))


# ---------------------------------------------------------------------------------------
@scenario_app.command("info")
def scenario_info(name: str = typer.Argument("colorado_springs", help="scenario name or folder")):
    """Summary: intersections with their directions, lanes, km of road, links, routes, demand."""
    t0 = time.perf_counter()
    sc = _load(name)
    g, inter = sc.lane_graph("signalized"), sc.intersections("signalized")
    normal = ~g.lane_internal & g.lane_passenger
    km = float(g.lane_length[normal].sum()) / 1000
    road_m = sum(float(g.lane_length[g.lanes_of_edge(e)[0]]) for e in np.flatnonzero(~g.edge_internal))
    console.print(f"[bold]{sc.name}[/]  {sc.description}")
    console.print(f"loaded and compiled in {time.perf_counter() - t0:.2f} s (both variants)")
    t = Table(title="network")
    t.add_column("item"); t.add_column("value", justify="right")
    rows = [
        ("junctions", len(g.junction_ids)), ("edges (normal)", int((~g.edge_internal).sum())),
        ("lanes (normal / internal)", f"{int((~g.lane_internal).sum())} / {int(g.lane_internal.sum())}"),
        ("road length (km, one lane per edge)", f"{road_m / 1000:.1f}"), ("lane length (km)", f"{km:.1f}"),
        ("junction links", g.n_links), ("foe pairs", len(g.foe_link)), ("traffic lights", len(g.tl_ids)),
        ("controlled intersections", inter.n), ("routes", len(sc.demand.routes)),
        ("demand (veh/h)", f"{sc.demand.total_rate * 3600:.0f}"),
    ]
    for k, v in rows:
        t.add_row(k, str(v))
    console.print(t)
    left = sc.metadata.get("controlled_selection", {}).get("left_out") or {}
    if left:
        console.print(f"left out of control: {len(left)} signalized junctions: "
                      + "; ".join(f"{j} ({why})" for j, why in left.items()))
    kept = set(sc.kept_signals)
    if kept:
        idx = [i for i, j in enumerate(inter.ids) if j in kept]
        console.print(f"partly signalized: intersections {', '.join(map(str, idx))} keep their signals when RVs run "
                      f"(RVs are asked at the other {inter.n - len(idx)})")
    it = Table(title="controlled intersections")
    for col in ("#", "junction", "directions", "movements per direction (incoming edge)", "downstream"):
        it.add_column(col)
    for i in range(inter.n):
        dirs = inter.directions(i)
        mov = "; ".join(f"{g.edge_ids[inter.dir_edge[d]]}: {','.join(inter.movements(d))}" for d in dirs)
        down = sorted({int(x) for x in inter.out_downstream[inter.out_ptr[i]:inter.out_ptr[i + 1]] if x >= 0})
        it.add_row(str(i), inter.ids[i][:40], str(len(dirs)), mov, ",".join(map(str, down)) or "-")
    console.print(it)


@scenario_app.command("import")
def scenario_import(
    net: Path = typer.Argument(..., help="SUMO network, NET.net.xml or NET.net.xml.gz"),
    routes: list[Path] = typer.Argument(None, help="SUMO route files (.rou.xml[.gz]): vehicles, routes, flows, trips"),
    out: Path = typer.Option(..., "--out", help="scenario folder to write"),
    period: Optional[float] = typer.Option(None, help="s the demand covers (default: the route files' departure span)"),
    controlled: Optional[str] = typer.Option(
        None, help="crossing (default: signalized junctions whose streams cross) | all-signals | all-priority "
                   "(every junction whose streams cross) | ID,ID,..."),
    licence: Optional[str] = typer.Option(None, "--licence", "--license", help="licence of the data, kept in scenario.json"),
    name: Optional[str] = typer.Option(None, help="scenario name (default: the folder's name)"),
    force: bool = typer.Option(False, "--force", help="replace an existing scenario folder"),
):
    """Build a scenario folder from a SUMO network and its route files (both variants, demand, checks)."""
    _need("sumo", "narl scenario import")
    from .scenarios.importer import import_scenario

    # the command as given (rebuilt from the options: sys.argv is not this command under a test runner)
    cmd = ["narl", "scenario", "import", str(net), *map(str, routes or []), "--out", str(out)]
    for flag, value in (("--period", period), ("--controlled", controlled), ("--licence", licence), ("--name", name)):
        if value is not None:
            cmd += [flag, f"{value:g}" if isinstance(value, float) else value]
    cmd += ["--force"] if force else []
    try:
        meta = import_scenario(net, routes or [], out, period=period, controlled=controlled, licence=licence,
                               force=force, name=name, command=shlex.join(cmd))
    except typer.Exit:
        raise
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError) as exc:
        _fail(str(exc))
    sel = meta["controlled_selection"]
    d = meta["demand_summary"]
    console.print(f"wrote {out}: {len(meta['controlled'])} controlled intersections "
                  f"({len(sel['left_out'])} signalized junctions left out), {d['routes']} routes, "
                  f"{d['total_rate_veh_per_s'] * 3600:.0f} veh/h over a period of {d['period_s']:g} s")


@scenario_app.command("keep-signals")
def scenario_keep_signals(
    source: str = typer.Argument(..., help="scenario name or folder to start from"),
    at: str = typer.Option(..., "--at", help="intersections that keep their signals: indexes as `narl scenario info` "
                                            "numbers them, or junction ids, comma-separated; or `auto`: the greedy "
                                            "rule on --seeds (in --backend, at --demand-scale; --strict, --safety)"),
    out: Path = typer.Option(..., "--out", help="scenario folder to write"),
    controller: str = typer.Option("fcfs", help="with --at auto: the controller the rule runs"),
    seeds: str = typer.Option("100,101,102", help="with --at auto: seeds the rule runs (keep them out of what you report)"),
    backend: str = typer.Option("light", help="with --at auto: the backend the rule judges in (light | sumo)"),
    demand_scale: float = typer.Option(1.0, help="with --at auto: multiplies every route rate in the rule's runs"),
    workers: int = typer.Option(1, help="with --at auto: runs at a time (SUMO: one process each)"),
    strict: bool = typer.Option(False, "--strict", help="with --at auto: hold the signals' passages and insertion "
                                "queue exactly (no tolerance for the seeds' noise)"),
    safety: bool = typer.Option(False, "--safety", help="with --at auto: then also drop each kept signal whose removal "
                                "holds the throughput, keeps waiting below the signals' and cuts collisions by a "
                                "quarter or more"),
    name: Optional[str] = typer.Option(None, help="scenario name (default: the folder's name)"),
    force: bool = typer.Option(False, "--force", help="replace an existing scenario folder"),
):
    """A partly signalized scenario: SOURCE with signals kept at some intersections (RVs are asked at the others)."""
    _need("sumo", "narl scenario keep-signals")
    from .scenarios.keep_signals import keep_signals

    if at != "auto" and (strict or safety):
        _fail("--strict and --safety belong to the rule: give them with --at auto")
    cmd = ["narl", "scenario", "keep-signals", source, "--at", at, "--out", str(out)]
    if at == "auto":
        cmd += ["--controller", controller, "--seeds", seeds]
        cmd += ["--backend", backend] if backend != "light" else []
        cmd += ["--demand-scale", f"{demand_scale:g}"] if demand_scale != 1.0 else []
        cmd += ["--strict"] if strict else []
        cmd += ["--safety"] if safety else []
    cmd += ["--name", name] if name is not None else []
    cmd += ["--force"] if force else []
    try:
        choice = None
        if at == "auto":
            from .scenarios.choose_signals import choose_kept_signals
            from .scenarios.keep_signals import KeepSignalsError

            if out.exists() and not force:  # before minutes of runs
                raise KeepSignalsError(f"{out} exists: give --force to replace it")
            seed_list = _int_list(seeds, "--seeds")
            _check_numbers(demand_scale=demand_scale)
            if workers < 1:
                _fail(f"--workers must be >= 1, got {workers}")
            choice = choose_kept_signals(source, controller, seed_list, backend=backend, demand_scale=demand_scale,
                                         workers=workers, strict=strict, safety=safety,
                                         log=lambda s: console.print(escape(s)))
            if not choice["kept"]:
                raise KeepSignalsError(f"the rule keeps no signal on {source} ({choice['rule']}): "
                                       f"{controller} waits less than the signals at every intersection; "
                                       "use the source as it is")
            at = ",".join(map(str, choice["kept"]))
            if not choice["holds"]:
                console.print(f"[bold yellow]warning:[/] with signals kept at {at}, {controller} does not hold the "
                              f"signals' throughput ({choice['criterion']}) and no unsignalized intersection passes "
                              "fewer vehicles than under the signals; the trace in scenario.json gives the figures")
        meta = keep_signals(source, at, out, force=force, name=name, command=shlex.join(cmd), choice=choice)
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError) as exc:
        _fail(str(exc))
    ks = meta["keep_signals"]
    console.print(f"wrote {out}: signals kept at intersections {', '.join(map(str, ks['kept_intersections']))} "
                  f"of {len(meta['controlled'])}; RVs are asked at the other "
                  f"{len(meta['controlled']) - len(meta['kept_signals'])} ({ks['seconds']:g} s)")


@scenario_app.command("list")
def scenario_list():
    """The built-in scenarios: shipped, suite (real networks) and generated at first use, with size and licence."""
    from .scenario import builtin_dir, read_scenario_folder
    from .scenarios import default_cache_dir
    from .scenarios.suite import entries

    rows = [{"name": "colorado_springs", "kind": "built in", "folder": builtin_dir() / "colorado_springs",
             "licence": "ODbL-1.0", "source": "OpenStreetMap; the NARL paper's demand"},
            {"name": "colorado_springs_kept_signals", "kind": "built in",
             "folder": builtin_dir() / "colorado_springs_kept_signals", "licence": "ODbL-1.0",
             "source": "colorado_springs with 7 of its 18 signals kept (narl scenario keep-signals)"}]
    rows += [{"name": "grid-RxC", "kind": "generated at first use", "folder": None,
              "licence": "generated", "source": "netgenerate grid, e.g. grid-3x3"}]
    rows += entries()
    t = Table(title=f"scenarios (generated ones are cached in {default_cache_dir()})")
    t.add_column("name", no_wrap=True)
    for col in ("kind", "junctions", "controlled", "veh/h", "source", "licence"):
        t.add_column(col, overflow="fold")
    for r in rows:
        size = ("-", "-", "-")
        if r["folder"] is not None:
            sc = read_scenario_folder(r["folder"])
            # junction count from the net's own ids, without compiling it (a list must stay quick)
            size = (str(_count_junctions(sc.net_path("signalized"))), str(len(sc.controlled)),
                    f"{sc.demand.total_rate * 3600:.0f}")
        t.add_row(r["name"], r["kind"], *size, r["source"], r["licence"])
    console.print(t)


def _count_junctions(net: Path) -> int:
    import gzip
    import xml.etree.ElementTree as ET

    opener = gzip.open if str(net).endswith(".gz") else open
    with opener(net, "rb") as f:
        return sum(1 for _, el in ET.iterparse(f) if el.tag == "junction" and el.get("type") != "internal")


@scenario_app.command("plot")
def scenario_plot(name: str = typer.Argument("colorado_springs"), out: Path = typer.Option(Path("map.png"), help="PNG file")):
    """Draw the network with the controlled intersections marked and numbered (numbers never overlap)."""
    from .rendering.network_map import plot_network

    sc = _load(name)
    plot_network(sc, out)
    console.print(f"wrote {out}")


# ---------------------------------------------------------------------------------------
@app.command()
def simulate(
    scenario: str = typer.Argument("colorado_springs"),
    controller: str = typer.Option("hv_signalized", help=CONTROLLER_HELP),
    duration: float = typer.Option(1500.0, help="s"),
    step_length: float = typer.Option(1.0, help="s"),
    rv_rate: Optional[float] = typer.Option(None, help="RV share (default 0 for HV baselines, 0.6 otherwise)"),
    seed: int = 0,
    demand_scale: float = 1.0,
    zone: float = typer.Option(30.0, help="control-zone length, m"),
    warmup: float = typer.Option(500.0, help="measurement starts here, s"),
    check_invariants: bool = typer.Option(False, "--check-invariants",
                                          help="check the engine's physics invariants after every step (slower)"),
):
    """Run a scenario with a controller and print the metrics table."""
    from tqdm import tqdm

    from .controllers import run_episode
    from .engine.invariants import InvariantViolation
    from .tables import metrics_table
    from .simulation import check_run_length

    _check_numbers(duration=duration, step_length=step_length, rv_rate=rv_rate, demand_scale=demand_scale, zone=zone,
                   warmup=warmup)
    sc = _load(scenario)
    res = _resolve(controller)
    if not res.answers_rvs and rv_rate:
        # refused rather than warned: under an HV baseline no RV is ever commanded, so the
        # run would measure RV-typed vehicles driving as HVs and look like a controller result
        _fail(f"--rv-rate is for the RV controllers (always_go, fcfs, plug-ins): with --controller {controller} the "
              "RVs would never get a command; leave --rv-rate out (HV baselines run with 0 RVs)")
    rv = rv_rate if rv_rate is not None else res.default_rv_rate
    engine_options = dict(step_length=step_length, control_zone_length=zone, check_invariants=check_invariants)
    try:
        n_steps = check_run_length(duration, step_length, len(sc.controlled))
        with tqdm(total=n_steps, desc=f"{sc.name} {res.name}", unit="step", file=sys.stderr) as bar:
            ep = run_episode(sc, res, seed=seed, duration=duration, rv_rate=rv, demand_scale=demand_scale,
                             measure_start=warmup if warmup < duration else 0.0,
                             progress=lambda e: bar.update(e.step_index - bar.n), **engine_options)
    except InvariantViolation as exc:
        _fail(f"physics invariant violated: {exc}")
    except (ValueError, FileNotFoundError) as exc:
        _fail(str(exc))
    wall = ep.wall_s
    s = ep.metrics
    controller = res.name
    console.print(metrics_table([(controller, s)], f"{sc.name}: {duration:g} s, step {step_length:g} s, RV {rv:.0%}, "
                                 f"window {s['window'][0]:g}-{s['window'][1]:g} s"))
    console.print(f"{s['vehicle_updates']:,} vehicle-updates in {wall:.2f} s = {s['vehicle_updates'] / wall:,.0f} /s")


@app.command()
def bench(
    step_lengths: str = typer.Option("1.0,0.5", help="comma-separated step lengths, s"),
    duration: float = 1500.0,
    grids: str = typer.Option("1,2,4,8,16", help="grid sizes for the scaling table"),
    sumo: bool = typer.Option(True, help="also run libsumo on the same departures"),
    training: bool = typer.Option(False, "--training", help="instead: the training benchmark (the learning half: "
                                                            "decision steps, transitions, updates and samples/s)"),
    device: str = typer.Option("cpu", help="--training: the learner's device for its GPU table (cpu | cuda)"),
    steps: int = typer.Option(100, help="--training: decision steps per training run"),
):
    """Engine vs libsumo on the same Colorado departures, and a scaling table over grids."""
    import resource

    if training:
        _need("train", "narl bench --training")
        from .agents.bench_training import print_tables

        try:
            print_tables(console, device, steps)
        except (ValueError, RuntimeError) as exc:
            _fail(str(exc))
        return

    from .simulation import make_departures, make_engine

    sc = _load("colorado_springs")
    dep = make_departures(sc, duration=duration, seed=0, rv_rate=0.0)
    t = Table(title=f"Colorado Springs, {duration:g} s, HV only, signalized, {len(dep)} departures")
    for col in ("step s", "engine veh-upd/s", "libsumo veh-upd/s", "ratio", "engine wall s", "sumo wall s"):
        t.add_column(col, justify="right")
    # warm up first: the first run in a process loads the compiled kernels, which is not
    # the engine's speed (it made the first row of this table up to 20 % slow)
    make_engine(sc, make_departures(sc, duration=120.0, seed=0, rv_rate=0.0), junction_mode="signal").run()
    for dt in [float(x) for x in step_lengths.split(",")]:
        eng = make_engine(sc, dep, junction_mode="signal", step_length=dt)
        t0 = time.perf_counter()
        eng.run()
        w = time.perf_counter() - t0
        ups = eng.metrics.vehicle_updates / w
        s_ups, s_wall = float("nan"), float("nan")
        if sumo:
            from .validation.replay import replay_departures_isolated

            r = replay_departures_isolated(sc.net_path("signalized"), dep, step_length=dt, duration=duration)
            s_ups, s_wall = r["updates_per_s"], r["wall_s"]
        t.add_row(f"{dt:g}", f"{ups:,.0f}", f"{s_ups:,.0f}", f"{ups / s_ups:.1f}x" if s_ups == s_ups else "-",
                  f"{w:.2f}", f"{s_wall:.2f}")
    console.print(t)
    # what SUMO's junction mechanism (the defaults since revision 11) costs: the same
    # departures with revision 10's rules, interleaved, the faster of two runs each
    from .engine.config import REVISION_10_JUNCTION_RULES

    rt = Table(title=f"right-of-way rules, Colorado Springs, {duration:g} s, step 1 s, HV only (the faster of 2 runs)")
    for col in ("junctions", "default veh-upd/s", "revision 10 rules veh-upd/s", "default / rev 10"):
        rt.add_column(col, justify="right")
    for mode, label in (("signal", "signalized"), ("priority", "unsignalized")):
        best = {"default": 0.0, "rev10": 0.0}
        for _ in range(2):
            for key, rules in (("default", {}), ("rev10", REVISION_10_JUNCTION_RULES)):
                eng = make_engine(sc, dep, junction_mode=mode, **rules)
                t0 = time.perf_counter()
                eng.run()
                best[key] = max(best[key], eng.metrics.vehicle_updates / (time.perf_counter() - t0))
        rt.add_row(label, f"{best['default']:,.0f}", f"{best['rev10']:,.0f}", f"{best['default'] / best['rev10']:.2f}")
    console.print(rt)
    gt = Table(title="scaling over grids (engine, signalized, 600 s, step 1 s)")
    for col in ("grid", "controlled", "veh-updates", "veh-upd/s", "us/veh-update", "wall s"):
        gt.add_column(col, justify="right")
    for n in [int(x) for x in grids.split(",")]:
        gsc = _load(f"grid-{n}x{n}")
        eng = make_engine(gsc, duration=600.0, seed=0, junction_mode="signal")
        t0 = time.perf_counter()
        eng.run()
        w = time.perf_counter() - t0
        u = eng.metrics.vehicle_updates
        gt.add_row(f"{n}x{n}", str(gsc.intersections().n), f"{u:,}", f"{u / w:,.0f}", f"{1e6 * w / max(u, 1):.2f}", f"{w:.2f}")
    console.print(gt)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    console.print(f"peak memory (this process): {peak:.0f} MiB")


@app.command()
def render(
    scenario: str = typer.Argument("colorado_springs"),
    controller: str = typer.Option("fcfs", help=CONTROLLER_HELP),
    out: Path = typer.Option(Path("rollout.mp4"), help=".mp4 or .gif (written to a temporary file, then renamed)"),
    duration: float = typer.Option(60.0, help="simulated s shown in the video"),
    speed: float = typer.Option(1.0, help="simulated s per s of video: 1 = real time, 2 = twice as fast; "
                                          "the video lasts duration / speed s"),
    fps: float = typer.Option(10.0, help="frames per s of video; frames between engine steps show positions "
                                         "interpolated along the lanes (drawing only: the run is unchanged). "
                                         "A GIF needs an fps that divides 100"),
    start: float = typer.Option(0.0, help="simulated s run before the first frame (not drawn), e.g. to fill the roads"),
    zoom: Optional[int] = typer.Option(None, help="zoom on this controlled intersection (index, see scenario info)"),
    zoom_radius: float = typer.Option(60.0, help="m shown around the zoomed intersection"),
    size: str = typer.Option("720x720", help="frame size WIDTHxHEIGHT in px"),
    seed: int = 0,
):
    """Write a video of a rollout at true speed: it lasts duration / speed s and shows start .. start + duration s."""
    _need("render", "narl render")
    from .rendering.video import check_output, render_rollout

    try:
        w, h = (int(x) for x in size.lower().split("x"))
    except ValueError:
        _fail(f"--size takes WIDTHxHEIGHT in px such as 720x720, got {size!r}")
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        _fail(f"--size must be between 64 and 4096 px each way, got {size!r}")
    try:
        check_output(out)  # before any work: an unwritable path must not cost a whole render
        name = sc_name(scenario)
        ctrl = _resolve(controller)
        r = render_rollout(name, ctrl, out, duration=duration, fps=fps, speed=speed, start=start, zoom_intersection=zoom,
                           zoom_radius=zoom_radius, seed=seed, size=(w, h))
    except (ValueError, FileNotFoundError) as exc:
        _fail(str(exc))
    console.print(f"wrote {r['path']}: {r['frames']} frames at {r['fps']:g} fps = {r['video_s']:g} s of video for "
                  f"{duration:g} simulated s ({r['speed']:g}x real time), made in {r['wall_s']:.0f} s")


def sc_name(name: str) -> str:
    _load(name)  # a clear error for an unknown scenario before any work
    return name


@app.command()
def train(
    scenario: str = typer.Option("colorado_springs"),
    backend: str = typer.Option("light", help="light | sumo"),
    policy: str = typer.Option("narl", help="narl | local"),
    rv_rate: float = 0.6,
    iterations: int = typer.Option(1000, help="training iterations (each env_steps_per_iteration decision steps)"),
    steps_per_iteration: int = typer.Option(100, help="decision steps per iteration"),
    seed: int = 0,
    device: str = typer.Option("auto", help="auto | cpu | cuda"),
    run_dir: Optional[Path] = typer.Option(None, help="default runs/<scenario>-<policy>-s<seed>"),
    duration: float = typer.Option(1500.0, help="simulated s per training episode"),
    warmup: float = typer.Option(500.0, help="s; the episode metrics are measured after it"),
    resume: bool = typer.Option(False, help="continue from run_dir's checkpoint"),
    overwrite: bool = typer.Option(False, help="replace the run already in run_dir (else a run there is refused)"),
    checkpoint_every: int = 50,
    learning_starts: int = typer.Option(5000, help="transitions before the first update"),
    buffer_capacity: int = 1_000_000,
    batch_size: int = 256,
    train_frequency: int = typer.Option(1, help="decision steps per gradient update"),
    target_update: int = typer.Option(2000, help="gradient updates between target-network syncs"),
    neighbor_weight: Optional[float] = typer.Option(
        None, help="alpha, the weight of R_neighbor (default: 1 for narl, 0 for local)"),
    local_waiting: str = typer.Option(
        "own", help="R_local: own (the paper: +w_own on Go, -w_own on Stop) | net (a Go also costs the "
                    "waiting of the most-waiting other direction)"),
    action_shield: Optional[str] = typer.Option(
        None, help="fcfs: a Go the policy chooses is carried out only where first-come-first-served would grant it "
                   "(else Stop), in training and wherever the checkpoint runs; default none"),
    conflict_penalty: Optional[float] = typer.Option(
        None, help="R_conflict: what a decision whose junction entry is a conflict costs (default 1, the paper's)"),
    gamma: float = typer.Option(0.99, help="discount factor (the paper: 0.99)"),
    hidden: str = typer.Option("512,512,512", help="hidden layer sizes, comma-separated (the paper: 512,512,512)"),
    demand_scale: float = typer.Option(1.0, help="multiplies every route rate of the scenario's demand"),
    num_envs: int = typer.Option(1, help="copies of the scenario stepped in lockstep (seeds seed + i), one forward "
                                         "pass for all their RVs"),
    replay_ratio: float = typer.Option(4.0, help="gradient samples learned per stored transition (4: the ratio of one "
                                                 "update per decision step on Colorado); 0: one update per "
                                                 "--train-frequency decision steps"),
    actor_learner: str = typer.Option("off", help="on: a learner process runs the updates while this one steps the "
                                                  "envs (two cores, not bit-reproducible) | off: one process"),
    threads: int = typer.Option(1, help="torch threads for the updates on CPU (2 pays from --batch-size 512 on)"),
):
    """Train one Rainbow DQN policy shared by all RVs; TensorBoard scalars under run_dir/tb."""
    _need("train", "narl train")
    from .agents.config import RainbowConfig
    from .agents.train import TrainArgs, train as run_train

    rd = run_dir or Path("runs") / f"{scenario}-{policy}-s{seed}"
    try:
        try:
            hidden_sizes = tuple(int(x) for x in hidden.split(","))
        except ValueError:
            raise ValueError(f"--hidden takes comma-separated layer sizes such as 512,512,512, got {hidden!r}") from None
        if actor_learner not in ("on", "off"):
            raise ValueError(f"--actor-learner takes on or off, got {actor_learner!r}")
        if not (math.isfinite(replay_ratio) and replay_ratio >= 0):
            raise ValueError(f"--replay-ratio must be a finite number >= 0 (0: one update per --train-frequency "
                             f"steps), got {replay_ratio!r}")
        cfg = RainbowConfig(env_steps_per_iteration=steps_per_iteration, learning_starts=learning_starts,
                            buffer_capacity=buffer_capacity, batch_size=batch_size, train_frequency=train_frequency,
                            target_update_period=target_update, gamma=gamma, hidden_sizes=hidden_sizes,
                            replay_ratio=replay_ratio or None)
        args = TrainArgs(scenario=sc_name(scenario), backend=backend, policy=policy, rv_rate=rv_rate,
                         iterations=iterations, seed=seed, device=device, run_dir=str(rd), duration=duration,
                         checkpoint_every=checkpoint_every, resume=resume, overwrite=overwrite,
                         num_envs=num_envs, actor_learner=actor_learner == "on", threads=threads,
                         env={"warmup": min(warmup, duration / 2), "demand_scale": demand_scale,
                              "action_shield": None if action_shield in (None, "none") else action_shield,
                              "reward": {"alpha": neighbor_weight, "local_waiting": local_waiting,
                                         **({} if conflict_penalty is None else {"conflict_penalty": conflict_penalty})}},
                         rainbow=cfg)
        r = run_train(args)
    except (ValueError, RuntimeError, FileNotFoundError) as exc:
        _fail(str(exc))
    if resume:
        console.print(f"resumed {rd} from iteration {r['start_iteration']}")
    console.print(f"checkpoint {r['checkpoint']}: {r['global_step']} decision steps x {r['num_envs']} copies, "
                  f"{r['transitions']} transitions, {r['updates']} updates, {r['episodes']} episodes in "
                  f"{r['wall_s']:.0f} s on {r['device']} ({r['env_steps_per_s']:.1f} env steps/s, "
                  f"{r['transitions_per_s']:.0f} transitions/s, {r['updates_per_s']:.1f} updates/s)")


@app.command()
def evaluate(
    scenario: str = typer.Option("colorado_springs"),
    backend: str = typer.Option("light", help="light | sumo"),
    methods: str = typer.Option("hv_signalized,hv_unsignalized,fcfs,local_rl,narl",
                                help="comma-separated: hv_signalized, hv_unsignalized, fcfs, always_go, local_rl, narl, "
                                     "and plug-ins NAME=SPEC (SPEC: module:attr | path/to/file.py:Name | checkpoint.pt), "
                                     "each a row of the table named NAME"),
    checkpoint: list[str] = typer.Option([], help="METHOD=PATH, e.g. narl=checkpoints/colorado_narl.pt"),
    runs: int = 3,
    first_seed: int = typer.Option(0, help="seeds first_seed .. first_seed + runs - 1"),
    duration: float = 1500.0,
    measure_last: float = 1000.0,
    rv_rate: float = 0.6,
    demand_scale: float = typer.Option(1.0, help="multiplies every route rate (same departures for every method)"),
    out_dir: Path = typer.Option(Path("runs/evaluate")),
    compare_with: Optional[Path] = typer.Option(None, help="another results folder (e.g. the source scenario's): "
                                                "every method is also paired with each baseline run there"),
    workers: int = typer.Option(1, help="runs at a time, each in a process of its own (1: one after another here)"),
):
    """The paper's protocol: a results table (markdown) and PNG plots; resumable."""
    from .agents.evaluate import EvalArgs, RunsFailedError, evaluate as run_eval, parse_methods

    _check_numbers(duration=duration, measure_last=measure_last, rv_rate=rv_rate, demand_scale=demand_scale)
    ckpts = _checkpoint_options(checkpoint)
    try:
        method_names, plugins = parse_methods(methods)
        args = EvalArgs(scenario=sc_name(scenario), backend=backend, methods=method_names, plugins=plugins,
                        checkpoints=ckpts, runs=runs, first_seed=first_seed, duration=duration,
                        measure_last=measure_last, rv_rate=rv_rate, demand_scale=demand_scale, out_dir=str(out_dir),
                        compare_with=str(compare_with) if compare_with else None, workers=workers)
        with _warnings_as_lines():
            r = run_eval(args)
    except (ValueError, FileNotFoundError, RunsFailedError) as exc:
        _fail(str(exc))
    console.print(r["table"])
    for note in r["notes"]:
        console.print(f"[yellow]warning:[/yellow] not held out: {note}")
    console.print(f"results: {r['csv']}; plots and table in {r['out_dir']}")


@app.command()
def validate(
    scenario: Optional[str] = typer.Option(None, help="default colorado_springs (--quick: grid-2x2)"),
    seeds: Optional[str] = typer.Option(None, help="comma-separated seeds (default 0,1,2; --quick: 0)"),
    scales: Optional[str] = typer.Option(None, help="comma-separated demand scales (default 0.5,0.75,1.0,1.25; --quick: 0.5,1.0)"),
    controllers: Optional[str] = typer.Option(None, help="comma-separated, from hv_signalized,hv_unsignalized,fcfs,always_go "
                                              "(default all four; --quick: hv_signalized,fcfs), and plug-ins NAME=SPEC "
                                              "(SPEC: module:attr | path/to/file.py:Name | checkpoint.pt)"),
    checkpoint: list[str] = typer.Option([], help="METHOD=PATH: also validate a trained policy, e.g. narl=runs/x/checkpoint.pt"),
    duration: Optional[float] = typer.Option(None, help="simulated s per run (default 1500; --quick: 300)"),
    measure_last: Optional[float] = typer.Option(None, help="s at the end of each run that are measured (default 1000; --quick: 200)"),
    rv_rate: float = typer.Option(0.6, help="RV share of the RV controllers"),
    out_dir: Optional[Path] = typer.Option(None, help="default runs/validate (--quick: runs/validate-quick)"),
    workers: int = typer.Option(1, help="SUMO processes at a time (one simulation per process)"),
    timeout: float = typer.Option(3600.0, help="s per SUMO run before it is killed and recorded as failed"),
    quick: bool = typer.Option(False, "--quick", help="reduced variant for CI (grid-2x2, 300 s, 1 seed, 2 scales, 2 controllers)"),
    suite: bool = typer.Option(False, "--suite", help="every network of `narl scenario list` (or those --scenario lists, "
                               "comma-separated) into one results folder; default 6 seeds, scales 0.75,1.0, 1000 s, last "
                               "700 s measured (--quick: grid-2x2, cologne1, ingolstadt1, 1 scale, 2 controllers, 300 s)"),
    executor: str = typer.Option("process", help="process (local process pool, --workers at a time) | ray (a local Ray, "
                                 "or the cluster at --address); every SUMO run in a fresh process either way"),
    address: Optional[str] = typer.Option(None, help="Ray cluster address for --executor ray (default: a local Ray)"),
    retries: int = typer.Option(0, help="make a failed run again up to N more times in this call (each failure is recorded)"),
    light_option: list[str] = typer.Option([], help="KEY=VALUE: an engine option for the light runs only, e.g. "
                                           "inside_foes=follow (a right-of-way rule judged against SUMO; recorded in "
                                           "the folder's settings); repeatable"),
    sumo_rows_from: Optional[Path] = typer.Option(None, help="a results folder of the same runs whose SUMO rows are "
                                                  "copied in instead of running SUMO again (they do not depend on "
                                                  "--light-option)"),
):
    """Replay the same demand on the light engine and on SUMO; CSV, report.md and plots with agreement metrics; resumable."""
    from .validation.executors import check_executor

    if retries < 0:
        _fail(f"--retries must be >= 0, got {retries}")
    try:
        check_executor(executor, address)
    except (ValueError, ImportError) as exc:
        _fail(str(exc))
    run_opts = dict(executor=executor, address=address, retries=retries)
    from .simulation import check_run_size
    from .validation.crosscheck import preflight, resolve_args, run_validation
    from .validation.sweep import parse_light_options

    try:
        light_options = parse_light_options(light_option)
    except ValueError as exc:
        _fail(str(exc))
    reuse = dict(light_options=light_options or None, sumo_rows_from=None if sumo_rows_from is None else str(sumo_rows_from))
    from .validation.sumo_runtime import SumoUnavailableError

    _check_numbers(duration=duration, measure_last=measure_last, rv_rate=rv_rate, timeout=timeout)

    def floats(text, what):
        try:
            return [float(x) for x in text.split(",") if x.strip()] if text is not None else None
        except ValueError:
            _fail(f"--{what} takes comma-separated numbers, got {text!r}")

    ckpts = _checkpoint_options(checkpoint)
    controller_names, plugins = None, {}
    if controllers is not None:
        from .controllers import parse_named_specs

        try:
            names, plugins = parse_named_specs(controllers, "--controllers")
        except ValueError as exc:
            _fail(str(exc))
        controller_names = [c for c in names if c not in plugins]
    seed_list = floats(seeds, "seeds")
    if seed_list is not None and any(s != int(s) for s in seed_list):
        _fail(f"--seeds takes comma-separated integers, got {seeds!r}")
    if suite:
        return _validate_suite(quick, scenario, seed_list, floats(scales, "scales"), controller_names, plugins, ckpts,
                               dict(duration=duration, measure_last=measure_last, rv_rate=rv_rate,
                                    out_dir=None if out_dir is None else str(out_dir), workers=workers, timeout=timeout,
                                    **reuse),
                               run_opts)
    try:
        args = resolve_args(quick, scenario=scenario, seeds=None if seed_list is None else [int(s) for s in seed_list],
                            scales=floats(scales, "scales"),
                            controllers=controller_names, plugins=plugins or None, checkpoints=ckpts,
                            duration=duration, measure_last=measure_last, rv_rate=rv_rate,
                            out_dir=None if out_dir is None else str(out_dir), workers=workers, timeout=timeout,
                            **reuse)
        sc = _load(args.scenario)  # a clear error for an unknown scenario before any work
        args.validate()
        # a duration the engines would round, or runs too big for memory: before any run
        check_run_size(sc, args.duration, demand_scale=max(args.scales))
        version = preflight(args)  # SUMO present, arguments and checkpoints fit: before any run
    except typer.Exit:  # _fail's own exit (a RuntimeError): already reported
        raise
    except SumoUnavailableError as exc:
        _fail(f"SUMO is needed for validate: {exc}")
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        _fail(str(exc))
    n = len(args.points())
    console.print(f"validate {args.scenario}: {len(args.methods)} controllers x {len(args.scales)} scales x "
                  f"{len(args.seeds)} seeds x 2 backends = {n} runs, {args.duration:g} s each (SUMO {version}); "
                  f"results in {args.out_dir}")
    with _warnings_as_lines():
        r = run_validation(args, check=False, **run_opts)
    console.print(f"{r['executed']} runs made now ({r['finished_before']} finished before), "
                  f"{len(r['failed'])} failed now")
    for label, err in r["failed"]:
        console.print(f"  [red]failed[/] {label}: {err[:300]}")
    if not r["complete"]:
        _fail(f"INCOMPLETE: {len(r['missing'])} of {n} runs missing; {r['report']} is marked INCOMPLETE "
              "(rerun the same command to retry them)")
    t = r["agreement"]["targets"]
    ag = r["agreement"]
    console.print(f"Spearman (waiting) {ag['spearman']['mean_waiting']:.3f}, Pearson per intersection "
                  f"{ag['pearson_per_intersection']:.3f}, throughput ratio {ag['throughput_ratio']:.3f}, "
                  f"wall-clock ratio light/SUMO {ag['wall_ratio']:.3f}")
    console.print("targets: " + ", ".join(f"{k} {'holds' if v else 'MISSED'}" for k, v in t.items()))
    console.print(f"report {r['report']}; plots {', '.join(r['plots'])}; results {r['csv']}")


def _validate_suite(quick, scenario, seed_list, scales, controller_names, plugins, ckpts, given, run_opts) -> None:
    """``narl validate --suite``: every network into one results folder, then the suite report."""
    from .simulation import check_run_size
    from .validation.suite import preflight_suite, resolve_suite_args, run_suite
    from .validation.sumo_runtime import SumoUnavailableError

    names = None if scenario is None else [x.strip() for x in scenario.split(",") if x.strip()]
    try:
        args = resolve_suite_args(quick, scenarios=names, seeds=None if seed_list is None else [int(s) for s in seed_list],
                                  scales=scales, controllers=controller_names, plugins=plugins or None,
                                  checkpoints=ckpts, **given)
        args.validate()
        for name in args.scenarios:  # a clear error for an unknown network before any work
            check_run_size(_load(name), args.base.duration, demand_scale=max(args.base.scales))
        version = preflight_suite(args)
    except typer.Exit:
        raise
    except SumoUnavailableError as exc:
        _fail(f"SUMO is needed for validate: {exc}")
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        _fail(str(exc))
    n = len(args.points())
    b = args.base
    console.print(f"validate --suite: {len(args.scenarios)} networks x {len(b.methods)} controllers x {len(b.scales)} "
                  f"scales x {len(b.seeds)} seeds x 2 backends = {n} runs, {b.duration:g} s each (SUMO {version}, "
                  f"executor {run_opts['executor']}); results in {b.out_dir}")
    with _warnings_as_lines():
        r = run_suite(args, check=False, **run_opts)
    console.print(f"{r['executed']} runs made now ({r['finished_before']} finished before), {len(r['failed'])} failed")
    for lab, err in r["failed"]:
        console.print(f"  [red]failed[/] {lab}: {err[:300]}")
    if not r["complete"]:
        _fail(f"INCOMPLETE: {len(r['missing'])} of {n} runs missing; {r['report']} is marked INCOMPLETE "
              "(rerun the same command to retry them)")
    for net, t in r["targets"].items():
        met = [k for k, v in t.items() if v["status"] == "met"]
        missed = [k for k, v in t.items() if v["status"] == "missed"]
        console.print(f"{net}: {len(met)} targets met, missed: {', '.join(missed) or 'none'}")
    console.print(f"report {r['report']}; plots {', '.join(r['plots'])}; results {r['csv']}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
