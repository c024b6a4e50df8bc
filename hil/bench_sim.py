"""``hil bench sim``: how fast the simulator runs the ch3 scenarios and ch6-elephant (every
device, SLAM, the ELM, GTSAM and the hybrid controller in one loop), and where the time goes.

For each scenario (and variant) it runs three times in simulated time with the scenario's seed:

1. a clean run, timed: the real-time factor (simulated seconds per wall and per CPU second);
2. the same with ``plant_stepping = "eager"`` (the plant stepped at every physics period, as a
   fixed-step simulator does): its cost, and how far its metrics are from the lazy run's;
3. a profiled run (`hil.profile.Profiler`): exclusive CPU time per node and per event kind,
   and a log of everything the plant node was asked to do (set-points, samples).

It then replays that log on a fresh plant with no other node (the plant model stepped alone,
as in the run) and reports the overhead of the engine, devices and trace on top of it:
``(clean wall - plant alone - controller) / plant alone``; replayed once more eagerly, the
log gives the physics' own lazy-vs-eager difference (tip, mm), free of the closed loop. The
controller is the algorithm under test, not overhead. For ch6-elephant, whose cost vision
sets, it also prints camera rendering + VO against everything else (``VISION_NODES``).
Targets are for the users' reference machine (2-core 2.0 GHz); ``--speed-ratio`` scales them
to this machine (about 3.4 here, measured from `make demo`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from threadpoolctl import threadpool_limits

from hil.argtypes import positive_float, positive_int
from hil.clock import SimClock
from hil.graph import GraphBuilder
from hil.messages import ActuatorTrack, PlantState
from hil.profile import REFERENCE_SPEED_RATIO, Profiler
from hil.runtime import Runtime
from hil.scenario.assemble import RECORDER, assemble
from hil.scenario.loader import load
from hil.scenario.model import Scenario

PLANT = "plant"
CONTROLLER = "controller"

#: (scenario, variant or "", real-time factor target on the 2-core 2.0 GHz machine)
RUNS: tuple[tuple[str, str, float], ...] = (
    ("ch3-cc-square", "", 20.0),
    ("ch3-cc-circle", "", 0.0),
    ("ch3-cc-circle", "realistic_plant", 10.0),
    ("ch3-cc-circle-drives", "", 5.0),
    ("ch6-elephant", "", 2.0),
)
#: Scenarios whose cost is set by vision: the nodes that render the camera's frames (emulator:
#: render + JPEG encode), receive them (driver: MJPEG decode) and run VO/SLAM on them. The
#: bench prints their time against everything else, which may cost VISION_OVERHEAD_TARGET on top.
VISION_NODES: dict[str, tuple[str, ...]] = {"ch6-elephant": ("camera_emulator", "camera", "slam")}
VISION_OVERHEAD_TARGET = 0.30
#: The engine, devices and trace may cost this fraction on top of the plant alone.
OVERHEAD_TARGET = 0.30
#: The rerun recording (``hil run --rrd``) may add this fraction to the run time ...
RECORDING_TARGET = 0.25
#: ... measured on the heaviest scenario (every device, five estimators and fusers).
RECORDING_SCENARIO = "ch6-occlusion"


@dataclass
class PlantLog:
    """What the plant node was asked, in order: (t_ns, "message", port, msg) / (t_ns, "sample",
    output, None) / (t_ns, "track", "actuator_track", msg): the drives' track the plant read
    while it was sampled (logged before that sample, which it feeds)."""

    events: list[tuple[int, str, str, Any]] = field(default_factory=list)


class LoggingProfiler(Profiler):
    """A profiler that also logs the plant node's deliveries and samples (for the replay)."""

    def __init__(self, clock: SimClock, node: str) -> None:
        super().__init__()
        self.sim_clock, self.node, self.log = clock, node, PlantLog()

    def call(self, node: str, kind: str, fn: Any, *args: Any) -> Any:
        events = self.log.events
        if node == self.node:
            if kind == "message":
                events.append((self.sim_clock.now_ns, kind, args[0].name, args[1]))
            elif kind == "sample":
                events.append((self.sim_clock.now_ns, kind, getattr(fn, "__name__", ""), None))
            return super().call(node, kind, fn, *args)
        out = super().call(node, kind, fn, *args)
        if isinstance(out, ActuatorTrack):  # read by the plant's sample, the last event logged
            events.insert(len(events) - 1, (self.sim_clock.now_ns, "track", "actuator_track", out))
        return out


@dataclass(frozen=True)
class SimFigures:
    """One scenario's figures."""

    label: str
    simulated_s: float
    wall_s: float
    cpu_s: float
    """CPU seconds of the clean run: what the run costs when the machine is not shared."""
    plant_alone_s: float
    profile: Profiler
    target_rtf: float
    eager_cpu_s: float = math.nan
    """CPU seconds of the same run with the plant stepped at every physics period."""
    fidelity: float = math.nan
    """Largest relative difference of any metric between the lazy and the eager run."""
    physics_mm: float = math.nan
    """Largest tip difference (mm) between the run's plant log replayed lazily and eagerly:
    the physics alone, open loop (a closed loop through vision can amplify ulps)."""

    @property
    def rtf(self) -> float:
        return self.simulated_s / self.wall_s

    @property
    def rtf_cpu(self) -> float:
        return self.simulated_s / max(self.cpu_s, 1e-9)

    def cpu_of(self, nodes: tuple[str, ...]) -> float:
        """These nodes' share of the profiled run, applied to the clean run's CPU time (the
        profiler's own cost inflates every node alike, so shares are what carry over)."""
        by_node = self.profile.by_node()
        total = sum(by_node.values())
        return self.cpu_s * sum(by_node.get(n, 0.0) for n in nodes) / total if total else 0.0

    @property
    def controller_s(self) -> float:
        """The controller's CPU s in the clean run."""
        return self.cpu_of((CONTROLLER,))

    @property
    def overhead(self) -> float:
        """(engine + devices + trace) / plant alone."""
        rest = self.cpu_s - self.plant_alone_s - self.controller_s
        return max(rest, 0.0) / max(self.plant_alone_s, 1e-9)


def _scenario(name: str, variant: str, overrides: list[str]) -> Scenario:
    sc = load(name, overrides)
    return sc.variants[variant] if variant else sc


def replay_plant(sc: Scenario, log: PlantLog,
                 eager: bool = False) -> tuple[float, NDArray[np.float64]]:
    """Redo the plant's logged work on a fresh plant node, with nothing else: the CPU seconds
    it took and the tip positions (n_samples, 3) mm it gave. ``eager``: stepped at every
    physics period up to each logged instant, as ``plant_stepping = "eager"`` steps it."""
    node: Any = assemble(sc).graph.nodes[PLANT]  # a lazy plant node: dt_ns, advance(ctx)
    b = GraphBuilder()
    b.add(node)
    clock = SimClock()
    rt = Runtime(b.build(), clock, sc.seed)
    ctx = rt.contexts[PLANT]
    outputs = {o.calc.__name__: o for o in node.outputs.values() if o.calc is not None}
    tips: list[NDArray[np.float64]] = []
    done = 0
    t0 = time.process_time()
    for t_ns, kind, name, msg in log.events:
        if kind == "track":
            ctx._latest[name] = msg  # what the plant's next advance reads
            continue
        if eager:  # one physics step per period, up to this instant
            for k in range(done + 1, t_ns // node.dt_ns + 1):
                clock._now_ns = k * node.dt_ns
                node.advance(ctx)
            done = max(done, t_ns // node.dt_ns)
        clock._now_ns = t_ns  # the replay owns this clock: jump straight to the logged instant
        if kind == "message":
            ctx._deliver(node.inputs[name], msg)
        else:
            out = outputs[name].calc(ctx)  # type: ignore[misc]
            if isinstance(out, PlantState):
                tips.append(out.tip_position_mm)
    cpu = time.process_time() - t0
    node.finish(ctx)
    return cpu, np.array(tips).reshape(-1, 3)


def timed_run(sc: Scenario) -> tuple[float, float, dict[str, float]]:
    """(wall s, CPU s, metrics) of one clean run in simulated time."""
    assembly = assemble(sc)
    rt = Runtime(assembly.graph, SimClock(), sc.seed)
    t0, c0 = time.perf_counter(), time.process_time()
    rt.run(sc.duration_s)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    table = rt.contexts[RECORDER].state.table()
    scores = assembly.task.metrics(table, assembly.task_params, sc.metrics, assembly.path_mm,
                                   assembly.closed)
    return wall, cpu, scores


def recording_overhead(name: str, duration_s: float, repeat: int) -> dict[str, float]:
    """Wall / CPU s of the main run without and with a rerun recording (to a temporary file).

    The best of ``repeat`` pairs; CPU time includes the recorder's drawing thread.
    """
    import tempfile
    from pathlib import Path

    import rerun as rr

    from hil.dashboard.recorder import Recorder

    sc = replace(load(name, [f"duration_s={duration_s:g}"]), variants={})
    best: dict[str, float] = {}
    for _ in range(repeat):
        assembly = assemble(sc)
        t0, c0 = time.perf_counter(), time.process_time()
        Runtime(assembly.graph, SimClock(), sc.seed).run(sc.duration_s)
        plain = (time.perf_counter() - t0, time.process_time() - c0)
        with tempfile.TemporaryDirectory() as tmp:
            rrd = Path(tmp) / "bench.rrd"
            rec = Recorder([rr.FileSink(str(rrd))], realtime=False)
            graph = rec.attach(assemble(sc), sc).graph
            t0, c0 = time.perf_counter(), time.process_time()
            Runtime(graph, SimClock(), sc.seed).run(sc.duration_s)
            dropped = rec.close()
            recorded = (time.perf_counter() - t0, time.process_time() - c0)
            size = rrd.stat().st_size
        figures = {"plain_wall_s": plain[0], "plain_cpu_s": plain[1],
                   "rrd_wall_s": recorded[0], "rrd_cpu_s": recorded[1],
                   "messages": float(rec.queue.handled), "dropped": float(dropped),
                   "rrd_mb": size / 1e6}
        figures["overhead_wall"] = figures["rrd_wall_s"] / figures["plain_wall_s"] - 1
        figures["overhead_cpu"] = figures["rrd_cpu_s"] / figures["plain_cpu_s"] - 1
        if not best or figures["overhead_cpu"] < best["overhead_cpu"]:
            best = figures
    return best


def max_relative_difference(a: dict[str, float], b: dict[str, float]) -> float:
    """Largest |a - b| / |b| over the metrics both have (0 where b is 0 and a equals it)."""
    diffs = [abs(a[k] - b[k]) / abs(b[k]) if b[k] else float(a[k] != b[k])
             for k in a if k in b and math.isfinite(a[k]) and math.isfinite(b[k])]
    return max(diffs, default=0.0)


def measure(name: str, variant: str, target_rtf: float, overrides: list[str],
            eager: bool = True, repeat: int = 3) -> SimFigures:
    """Clean timed runs (the best of ``repeat``, as timeit does: other load only adds time),
    profiled run, plant replay, and (``eager``) the fixed-step run."""
    sc = _scenario(name, variant, overrides)
    runs = [timed_run(sc) for _ in range(max(repeat, 1))]
    wall, cpu = min(r[0] for r in runs), min(r[1] for r in runs)
    scores = runs[0][2]
    eager_cpu, fidelity = math.nan, math.nan
    if eager:
        _, eager_cpu, eager_scores = timed_run(replace(sc, plant_stepping="eager"))
        fidelity = max_relative_difference(scores, eager_scores)
    clock = SimClock()
    prof = LoggingProfiler(clock, PLANT)
    Runtime(assemble(sc).graph, clock, sc.seed, profiler=prof).run(sc.duration_s)
    replays = [replay_plant(sc, prof.log) for _ in range(max(repeat, 1))]
    alone = min(cpu for cpu, _ in replays)
    tips, eager_tips = replays[0][1], replay_plant(sc, prof.log, eager=True)[1]
    physics_mm = float(np.abs(tips - eager_tips).max()) if len(tips) else 0.0
    label = f"{name}" + (f" [{variant}]" if variant else "")
    return SimFigures(label, sc.duration_s, wall, cpu, alone, prof, target_rtf, eager_cpu,
                      fidelity, physics_mm)


def _breakdown(console: Console, f: SimFigures) -> None:
    total = f.profile.total_s() or 1e-9
    t = Table(title=f"{escape(f.label)}: where the time goes (profiled run, exclusive seconds)")
    for col in ("node", "seconds", "share", "calls"):
        t.add_column(col, justify="left" if col == "node" else "right")
    calls: dict[str, int] = {}
    for (node, _), n in f.profile.calls.items():
        calls[node] = calls.get(node, 0) + n
    for node, s in sorted(f.profile.by_node().items(), key=lambda kv: -kv[1]):
        t.add_row(node, f"{s:.3f}", f"{100 * s / total:.1f} %", f"{calls[node]:,}")
    console.print(t)
    kinds = ", ".join(f"{k} {s:.3f} s ({100 * s / total:.0f} %)"
                      for k, s in sorted(f.profile.by_kind().items(), key=lambda kv: -kv[1]))
    console.print(f"  by event kind: {kinds}")


def main(argv: list[str]) -> int:
    """Print the simulator figures; returns 0 (targets are reported, not enforced)."""
    ap = argparse.ArgumentParser(prog="hil bench sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speed-ratio", type=positive_float, default=REFERENCE_SPEED_RATIO,
                    help="this machine's speed / the 2-core 2.0 GHz reference "
                    f"(default {REFERENCE_SPEED_RATIO:g})")
    ap.add_argument("--only", default="", help="run only scenarios whose label contains this")
    ap.add_argument("--repeat", type=positive_int, default=3,
                    help="clean runs per scenario; the best is reported (default 3)")
    ap.add_argument("--no-eager", action="store_true",
                    help="skip the eager (fixed-step) comparison runs")
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    metavar="KEY=VALUE", help="override a scenario key (e.g. duration_s=20)")
    ap.add_argument("--recording-s", type=float, default=10.0, metavar="S",
                    help=f"simulated s of {RECORDING_SCENARIO} for the rerun recording's "
                    "overhead (0: skip; default 10)")
    args = ap.parse_args(argv)
    # BLAS on one thread, as `hil run` (hil.run): OpenBLAS threads spinning on the small
    # matrices of the GP controllers and fusers only burn a shared machine's cores
    with threadpool_limits(limits=1, user_api="blas"):
        return _bench(args)


def _bench(args: argparse.Namespace) -> int:
    """The runs and their tables (``main`` after parsing)."""
    console = Console(width=max(Console().width, 170))  # the table is wide; never squash it
    labels = [name + (f" [{variant}]" if variant else "") for name, variant, _ in RUNS]
    if args.only and not any(args.only in label for label in labels):
        print(f"error: --only {args.only!r} matches no scenario; the scenarios are: "
              f"{', '.join(labels)}", file=sys.stderr)
        return 2
    figures = []
    for (name, variant, target), label in zip(RUNS, labels, strict=True):
        if args.only and args.only not in label:
            continue
        console.print(f"running {escape(label)} ...")
        figures.append(measure(name, variant, target, args.overrides, eager=not args.no_eager,
                               repeat=args.repeat))
    for f in figures:
        _breakdown(console, f)
    t = Table(title=f"simulator speed (targets x{args.speed_ratio:g} for this machine)")
    for col in ("scenario", "sim s", "wall s", "CPU s", "x RT wall", "x RT CPU", "target", "",
                "eager CPU s", "metrics vs eager", "tip vs eager mm", "plant alone s",
                "controller s", "overhead"):
        t.add_column(col, justify="left" if col == "scenario" else "right")
    for f in figures:
        target_here = f.target_rtf * args.speed_ratio
        ok = "" if not f.target_rtf else ("meets" if f.rtf_cpu >= target_here else "BELOW")
        over_ok = "ok" if f.overhead <= OVERHEAD_TARGET else f"> {OVERHEAD_TARGET:.0%}"
        t.add_row(escape(f.label), f"{f.simulated_s:g}", f"{f.wall_s:.2f}", f"{f.cpu_s:.2f}",
                  f"{f.rtf:.1f}x", f"{f.rtf_cpu:.1f}x",
                  f"{target_here:.0f}x" if f.target_rtf else "-", ok,
                  f"{f.eager_cpu_s:.2f}", f"{100 * f.fidelity:.2g} %", f"{f.physics_mm:.1e}",
                  f"{f.plant_alone_s:.3f}", f"{f.controller_s:.3f}",
                  f"{f.overhead:.0%} ({over_ok})")
    console.print(t)
    console.print("eager = the same scenario and seed with plant_stepping = \"eager\" (the "
                  "plant stepped at every physics period, as a fixed-step simulator does); "
                  "'metrics vs eager' is the largest relative difference of any metric. 'tip vs "
                  "eager' is the physics alone, open loop: the largest tip difference between "
                  "the run's plant log (its inputs and reads) replayed lazily and eagerly. A "
                  "closed loop through the camera can amplify its ulps into different metrics.")
    console.print("x RT = simulated s per wall / CPU second (the CPU figure is what a machine "
                  "that is not shared gives; targets are judged on it). overhead = (CPU - plant "
                  "alone - controller) / plant alone: the engine, devices, task and trace on top "
                  "of the run's plant log replayed on a fresh plant with no other node.")
    for f in figures:
        _print_vision(console, f, args.speed_ratio)
    if args.recording_s > 0:
        _print_recording(console, args.recording_s, args.repeat)
    return 0


def _print_vision(console: Console, f: SimFigures, speed_ratio: float) -> None:
    """Camera rendering + VO vs the rest, for the scenarios of VISION_NODES."""
    nodes = VISION_NODES.get(f.label.split(" [")[0])
    if not nodes:
        return
    vision = f.cpu_of(nodes)
    rest = f.cpu_s - vision
    ratio = rest / max(vision, 1e-9)
    ok = "ok" if ratio <= VISION_OVERHEAD_TARGET else f"> {VISION_OVERHEAD_TARGET:.0%}"
    console.print(f"{escape(f.label)}: camera rendering + VO ({', '.join(nodes)}) "
                  f"{vision:.2f} s CPU, alone {f.simulated_s / max(vision, 1e-9):.1f}x RT here "
                  f"({f.simulated_s / max(vision, 1e-9) / speed_ratio:.1f}x on the reference); "
                  f"everything else {rest:.2f} s = {ratio:.0%} on top ({ok}, target <= "
                  f"{VISION_OVERHEAD_TARGET:.0%})")


def _print_recording(console: Console, duration_s: float, repeat: int) -> None:
    console.print(f"rerun recording overhead: {RECORDING_SCENARIO}, {duration_s:g} s, main run, "
                  f"best of {repeat} ...")
    r = recording_overhead(RECORDING_SCENARIO, duration_s, repeat)
    ok = "ok" if r["overhead_cpu"] <= RECORDING_TARGET else f"> {RECORDING_TARGET:.0%}"
    console.print(f"  without: {r['plain_wall_s']:.2f} s wall, {r['plain_cpu_s']:.2f} s CPU; "
                  f"with --rrd: {r['rrd_wall_s']:.2f} s wall, {r['rrd_cpu_s']:.2f} s CPU "
                  f"(recorder thread included)")
    console.print(f"  overhead {r['overhead_cpu']:+.1%} CPU ({ok}, target <= "
                  f"{RECORDING_TARGET:.0%}, on CPU as above), {r['overhead_wall']:+.1%} wall; "
                  f"{r['messages']:.0f} messages drawn, {r['dropped']:.0f} dropped, "
                  f"{r['rrd_mb']:.1f} MB")


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
