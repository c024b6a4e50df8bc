"""The ``hil`` command line: run, validate, list, serve, bench (+ registered sub-commands).

Exit codes: 0 ok, 2 user error (bad scenario, bad arguments), 1 internal error.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from hil import registry
from hil.errors import HilError

DEFAULT_SCENARIO = "ch3-cc-square"
console = Console(stderr=True)
out = Console()


class UserError(HilError):
    """Bad command-line usage."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hil", description="continuum-hil: HIL emulation for continuum robots")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a scenario and report its metrics")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override any scenario value, e.g. --set controller.kp=0.5")
    run.add_argument("--json", help="write metrics JSON here")
    run.add_argument("--trace", help="write the per-control-step trace (.csv or .parquet)")
    run.add_argument("--plot", help="write a PNG: path vs tip, tracking error, actuators")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true", help="simulated time, as fast as possible "
                      "(default)")
    mode.add_argument("--realtime", action="store_true", help="wall-clock time")
    val = sub.add_parser("validate", help="check a scenario (schema and graph) without running")
    val.add_argument("scenario")
    val.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    lst = sub.add_parser("list", help="registered plants, devices, estimators, fusers, "
                         "controllers")
    lst.add_argument("--params", metavar="TYPE", help="show the scenario keys of one component "
                     "type (e.g. tendon_planar, cc_model, ndi_aurora)")
    for name, helptext in (("serve", "run one device emulator as its own process"),
                           ("bench", "run benchmarks (e.g. hil bench devices)")):
        sp = sub.add_parser(name, help=helptext, add_help=False)
        sp.add_argument("target", nargs="?")
        sp.add_argument("args", nargs=argparse.REMAINDER)
    for ep in entry_points(group=registry.GROUP_PREFIX + "commands"):
        sp = sub.add_parser(ep.name, help="(plugin command)", add_help=False)
        sp.add_argument("args", nargs=argparse.REMAINDER)
    return p


def _cmd_run(args: argparse.Namespace) -> int:
    from hil.run import run_with_variants
    from hil.scenario import Scenario, load
    from hil.trace import write_path, write_trace

    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    sc = load(args.scenario, overrides)
    with Progress(TextColumn("[bold]{task.description}[/]"), BarColumn(),
                  TextColumn("{task.completed:.1f}/{task.total:.1f} s sim"), TimeElapsedColumn(),
                  console=console, transient=False) as bar:

        def progress_for(name: str, scen: Scenario) -> Callable[[float], None]:
            label = f"{sc.name} seed {sc.seed}" + (f" variant {name}" if name else "")
            task = bar.add_task(label, total=scen.duration_s)
            return lambda t: bar.update(task, completed=t)

        result, results = run_with_variants(sc, realtime=args.realtime, progress_for=progress_for)
    out.print(_metrics_table(sc.name, sc.seed, result.metrics,
                             {n: r.metrics for n, r in results.items()}))
    wall = result.wall_s + sum(r.wall_s for r in results.values())
    n_runs = 1 + len(results)
    if args.realtime:
        late = max([result.max_lateness_s, *(r.max_lateness_s for r in results.values())])
        console.print(f"real time: {wall:.2f} s wall for {n_runs} x {sc.duration_s:g} s; events "
                      f"ran at most {late * 1e3:.2f} ms late")
    else:
        console.print(f"wall time {wall:.2f} s for {n_runs} x {sc.duration_s:g} s simulated "
                      f"({n_runs * sc.duration_s / max(wall, 1e-9):.1f}x real time)")
    json_path = args.json or sc.outputs.json
    if json_path:
        result.write_json(json_path)
        console.print(f"metrics -> {json_path}")
    trace_path = args.trace or sc.outputs.trace
    if trace_path:
        write_trace(trace_path, result.table)
        write_path(f"{trace_path}.path.csv", result.path_mm)
        for name, r in results.items():
            stem = Path(trace_path)
            write_trace(stem.with_name(f"{stem.stem}.{name}{stem.suffix}"), r.table)
        console.print(f"trace -> {trace_path} (+ reference polyline {trace_path}.path.csv)")
    plot_path = args.plot or sc.outputs.plot
    if plot_path:
        from hil.plots import plot_run

        plot_run(plot_path, f"{sc.name} (seed {sc.seed})", result.path_mm,
                 {"this run": result.table} | {n: r.table for n, r in results.items()})
        console.print(f"plot -> {plot_path}")
    return 0


def _metrics_table(name: str, seed: int, main: dict[str, float],
                   variants: dict[str, dict[str, float]]) -> Table:
    """Overall metrics of the main run beside each variant (same scenario, same seed)."""
    table = Table(title=f"{name} (seed {seed})")
    table.add_column("metric")
    table.add_column("this run", justify="right")
    for v in variants:
        table.add_column(v, justify="right")
        table.add_column("change", justify="right")
    for k, value in main.items():
        if "." in k:
            continue
        row = [k, f"{value:.4g}"]
        for other in variants.values():
            ov = other.get(k, float("nan"))
            change = f"{100 * (value - ov) / abs(ov):+.1f} %" if ov and k != "control_steps" else ""
            row += [f"{ov:.4g}", change]
        table.add_row(*row)
    return table


def _cmd_validate(args: argparse.Namespace) -> int:
    from hil.scenario import load
    from hil.scenario.assemble import assemble

    sc = load(args.scenario, args.overrides)
    graph = assemble(sc).graph
    out.print(f"[green]ok[/]: {sc.file} — {len(graph.nodes)} nodes, "
              f"{len(graph.connections)} connections")
    out.print(graph.describe())
    return 0


def _cmd_params(type_name: str) -> int:
    """The scenario keys of one registered component: name, type, default."""
    from hil.schema import field_docs

    kinds = [k for k in ("plants", "devices", "estimators", "fusers", "controllers")
             if type_name in registry.names(k)]
    if not kinds:
        known = sorted({n for k in registry.KINDS if k != "links" for n in registry.names(k)})
        raise UserError(f"hil list --params: no component type {type_name!r}"
                        f"{registry.unknown_name_hint(type_name, known)}")
    factory = registry.load(kinds[0], type_name)
    table = Table(title=f"{type_name} ({kinds[0][:-1]}): keys of its scenario table",
                  title_justify="left")
    for col in ("key", "type", "default"):
        table.add_column(col)
    table.add_row("type", "a string", repr(type_name))
    for name, hint, default in field_docs(factory.Params):
        table.add_row(name, hint, default)
    out.print(table)
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from hil.paths import BUILTIN
    from hil.scenario.loader import scenario_dirs

    if args.params:
        return _cmd_params(args.params)

    for kind, title in registry.KINDS.items():
        table = Table(title=title, show_header=False, title_justify="left")
        table.add_column("name", style="bold")
        table.add_column("description")
        for name in registry.names(kind):
            try:
                desc = registry.describe(kind, name)
            except HilError as exc:
                desc = f"[red]unavailable[/]: {exc}"
            table.add_row(name, desc)
        if not registry.names(kind):
            table.add_row("(none yet)", "")
        out.print(table)
    out.print(f"paths: {', '.join(BUILTIN)}, or a CSV file of x_mm,y_mm,z_mm")
    found = sorted({f.stem for d in scenario_dirs() if d.is_dir() for f in d.glob("*.toml")})
    out.print(f"scenarios: {', '.join(found)}")
    return 0


def _plugin(group: str, name: str | None, args: list[str]) -> int:
    known = registry.names(group)
    if not name or name in ("-h", "--help"):
        out.print(f"hil {group}: one of {', '.join(known) or 'none'}")
        return 0 if name else 2
    return int(registry.load(group, name, what=f"hil {group} target")(args) or 0)


def _cmd_bench(target: str | None, args: list[str]) -> int:
    known = registry.names("bench")
    chosen = [n for n in known if target and (n == target or n.startswith(f"{target}."))]
    if not chosen:
        raise UserError(f"hil bench {target or ''}: expected a group or name; known: "
                        f"{', '.join(sorted({n.split('.')[0] for n in known} | set(known)))}")
    status = 0
    for name in chosen:
        console.rule(f"bench {name}")
        status |= int(registry.load("bench", name)(args) or 0)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hil`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        # pass-through commands take their own options (argparse's REMAINDER would claim them);
        # they are still declared in the parser so that `hil --help` lists them
        if argv and argv[0] in registry.names("commands"):
            return _plugin("commands", argv[0], argv[1:])
        if argv and argv[0] in ("serve", "bench"):
            target = argv[1] if len(argv) > 1 else None
            if argv[0] == "serve":
                return _plugin("serve", target, argv[2:])
            return _cmd_bench(target, argv[2:])
        args = _parser().parse_args(argv)
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "validate":
            return _cmd_validate(args)
        return _cmd_list(args)
    except HilError as exc:
        console.print(f"[red]error:[/] {exc}", highlight=False, markup=True, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception:  # internal error: show the traceback, exit 1
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
