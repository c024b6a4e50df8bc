"""The ``hil`` command line: run, validate, list, serve, bench (+ registered sub-commands).

Exit codes: 0 ok, 2 user error (bad scenario, bad arguments), 1 internal error.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Callable, Sequence
from importlib.metadata import PackageNotFoundError, entry_points, version
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape
from rich.padding import Padding
from rich.table import Table

from hil import registry
from hil.dashboard import cli as dashboard
from hil.errors import HilError
from hil.progress import sim_bar
from hil.scenario.loader import warnings as scenario_warnings

if TYPE_CHECKING:
    from hil.scenario import Scenario

DEFAULT_SCENARIO = "ch3-cc-square"
#: Names `hil list --params` takes for the scenario's own tables ("scenario": top-level keys).
SCENARIO_TABLES = ("scenario", "reference", "metrics", "outputs", "disturbances", "variants")
console = Console(stderr=True)
out = Console()


class UserError(HilError):
    """Bad command-line usage."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{self.prog}: {message}")


def _version() -> str:
    try:
        return version("continuum-hil")
    except PackageNotFoundError:
        return "(not installed)"


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hil", description="continuum-hil: HIL emulation for continuum robots")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a scenario and report its metrics")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override any scenario value, e.g. --set controller.kp=0.5")
    run.add_argument("--quick", action="store_true", help="apply the scenario's [quick] "
                     "overrides first (a short smoke run; --set still wins)")
    run.add_argument("--json", help="write metrics JSON here")
    run.add_argument("--trace", help="write the per-control-step trace (.csv or .parquet)")
    run.add_argument("--plot", help="write a PNG: path vs tip, tracking error, actuators")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true", help="simulated time, as fast as possible "
                      "(default)")
    mode.add_argument("--realtime", action="store_true", help="wall-clock time")
    dashboard.add_run_options(run)
    val = sub.add_parser("validate", help="check a scenario and each of its variants (schema and "
                         "graph) without running")
    val.add_argument("scenario")
    val.add_argument("--seed", type=int, help="override the scenario's seed")
    val.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    val.add_argument("--quick", action="store_true", help="validate the [quick] smoke run")
    dashboard.add_view_parser(sub)
    lst = sub.add_parser("list", help="registered plants, devices, estimators, fusers, "
                         "controllers; `hil list scenarios` for the scenario files")
    lst.add_argument("what", nargs="?", choices=["scenarios"],
                     help="scenarios: the scenario files with their descriptions")
    lst.add_argument("--params", metavar="TYPE", help="show the scenario keys of one component "
                     "type (e.g. tendon_planar, cc_model, ndi_aurora) or of a scenario table: "
                     f"{', '.join(SCENARIO_TABLES)}")
    for name, helptext in (("serve", "run one device emulator as its own process"),
                           ("bench", "run benchmarks (e.g. hil bench devices)"),
                           ("calibrate", "run a calibration that writes a file an estimator "
                            "loads (e.g. hil calibrate fbg-shape)")):
        sp = sub.add_parser(name, help=helptext, add_help=False)
        sp.add_argument("target", nargs="?")
        sp.add_argument("args", nargs=argparse.REMAINDER)
    for ep in entry_points(group=registry.GROUP_PREFIX + "commands"):
        sp = sub.add_parser(ep.name, help="(plugin command)", add_help=False)
        sp.add_argument("args", nargs=argparse.REMAINDER)
    return p


def _echo(line: str) -> None:
    """One terminal line, never wrapped (URLs stay clickable and parseable)."""
    console.print(line, markup=False, highlight=False, soft_wrap=True)


def _cmd_run(args: argparse.Namespace) -> int:
    sc = _load(args)
    outputs = _output_paths(args, sc)  # checked now, so that a long run's results are not lost
    dashboard.check_run_options(args)
    for warning in scenario_warnings(sc):
        console.print(f"[yellow]warning:[/] {escape(warning)}", highlight=False, soft_wrap=True)
    session = dashboard.open_session(args, args.realtime, _echo)
    try:
        return _run_and_report(args, sc, outputs, session)
    finally:
        if session is not None:
            session.stop()


def _run_and_report(args: argparse.Namespace, sc: Scenario, outputs: tuple[str, str, str],
                    session: dashboard.Session | None) -> int:
    from hil.run import run_with_variants
    from hil.trace import write_path, write_trace

    with sim_bar(console) as bar:

        def progress_for(name: str, scen: Scenario) -> Callable[[float], None]:
            label = f"{sc.name} seed {sc.seed}" + (f" variant {name}" if name else "")
            task = bar.add_task(label, total=scen.duration_s)
            return lambda t: bar.update(task, completed=t)

        result, results = run_with_variants(
            sc, realtime=args.realtime, progress_for=progress_for,
            overrides=("--quick",) * args.quick + tuple(args.overrides),
            attach=session.recorder.attach if session is not None else None)
    out.print(_metrics_table(sc.name, sc.seed, result.metrics,
                             {n: r.metrics for n, r in results.items()}))
    if result.estimators:
        out.print(_estimators_table(result.estimators,
                                    {n: r.estimators for n, r in results.items()}))
    for name, r in ({"": result} | results).items():
        for stream in r.streams:
            if stream.gaps:
                where = f" (variant {name})" if name else ""
                console.print(f"[yellow]warning:[/] stream gaps{where}: "
                              f"{escape(stream.describe())}", highlight=False, soft_wrap=True)
    wall = result.wall_s + sum(r.wall_s for r in results.values())
    n_runs = 1 + len(results)
    if args.realtime:
        late = max([result.max_lateness_s, *(r.max_lateness_s for r in results.values())])
        console.print(f"real time: {wall:.2f} s wall for {n_runs} x {sc.duration_s:g} s; events "
                      f"ran at most {late * 1e3:.2f} ms late")
    else:
        console.print(f"wall time {wall:.2f} s for {n_runs} x {sc.duration_s:g} s simulated "
                      f"({n_runs * sc.duration_s / max(wall, 1e-9):.1f}x real time)")
    json_path, trace_path, plot_path = outputs
    if json_path:
        result.write_json(json_path)
        console.print(f"metrics -> {json_path}")
    if trace_path:
        write_trace(trace_path, result.table)
        write_path(f"{trace_path}.path.csv", result.path_mm)
        for name, r in results.items():
            stem = Path(trace_path)
            write_trace(stem.with_name(f"{stem.stem}.{name}{stem.suffix}"), r.table)
        console.print(f"trace -> {trace_path} (+ reference polyline {trace_path}.path.csv)")
    if plot_path:
        from hil.plots import plot_run

        plot_run(plot_path, f"{sc.name} (seed {sc.seed})", result.path_mm,
                 {"this run": result.table} | {n: r.table for n, r in results.items()})
        console.print(f"plot -> {plot_path}")
    if session is not None:
        dashboard.finish_session(session, args, _echo)
    return 0


def _load(args: argparse.Namespace) -> Scenario:
    """The scenario with ``--quick``, then ``--set`` overrides (and ``--seed``) applied."""
    from hil.scenario import load

    seed = [f"seed={args.seed}"] if args.seed is not None else []
    return load(args.scenario, [*args.overrides, *seed], quick=args.quick)


def _output_paths(args: argparse.Namespace, sc: Scenario) -> tuple[str, str, str]:
    """JSON, trace and plot paths (option, else the scenario's [outputs]); each one checked."""
    from hil.run import check_writable

    paths = (args.json or sc.outputs.json, args.trace or sc.outputs.trace,
             args.plot or sc.outputs.plot)
    for option, key, path in zip(("--json", "--trace", "--plot"), ("json", "trace", "plot"),
                                 paths, strict=True):
        if path:
            given = getattr(args, key) == path
            check_writable(path, option if given else f"{sc.file}: outputs.{key} =")
    trace = paths[1]
    if trace:
        if Path(trace).suffix not in (".csv", ".parquet"):
            raise UserError(f"--trace {trace}: expected a .csv or .parquet file name")
        if Path(trace).suffix == ".parquet":
            try:
                import pandas  # noqa: F401
                import pyarrow  # noqa: F401
            except ImportError as exc:
                raise UserError(f"--trace {trace}: parquet needs pandas and pyarrow ({exc}); "
                                "write a .csv instead") from None
    return paths


def _metrics_table(name: str, seed: int, main: dict[str, float],
                   variants: dict[str, dict[str, float]]) -> Table:
    """Overall metrics of the main run beside each variant (same scenario, same seed).

    The change column is the variant relative to this run: (variant - this run) / |this run|.
    """
    from hil.run import relative_change_pct

    table = Table(title=f"{name} (seed {seed})")
    table.add_column("metric")
    table.add_column("this run", justify="right")
    for v in variants:
        table.add_column(v, justify="right")
        table.add_column("vs this run", justify="right")
    for k, value in main.items():
        if "." in k:
            continue
        row = [k, f"{value:.4g}"]
        for other in variants.values():
            ov = other.get(k, float("nan"))
            pct = relative_change_pct({k: ov}, {k: value}).get(k)
            row += [f"{ov:.4g}", "" if pct is None or pct != pct else f"{pct:+.1f} %"]
        table.add_row(*row)
    return table


def _fmt(value: object) -> str:
    return f"{value:.4g}" if isinstance(value, float | int) else str(value)


def _estimators_table(main: dict[str, dict[str, object]],
                      variants: dict[str, dict[str, dict[str, object]]]) -> Table:
    """Each estimator's figures against ground truth, beside each variant's."""
    table = Table(title="estimators, against ground truth at their sample times")
    table.add_column("estimator")
    table.add_column("figure")
    table.add_column("this run", justify="right")
    for v in variants:
        table.add_column(v, justify="right")
    for est, figures in main.items():
        for k, value in figures.items():
            table.add_row(est, k, _fmt(value),
                          *(_fmt(other.get(est, {}).get(k, "")) for other in variants.values()))
    return table


def _cmd_validate(args: argparse.Namespace) -> int:
    """Schema and graph checks of the scenario and of every variant, as `run` makes them."""
    from hil.scenario.assemble import assemble

    sc = _load(args)
    graph = assemble(sc).graph
    for name, variant in sc.variants.items():
        try:
            vgraph = assemble(variant).graph
        except HilError as exc:
            msg = str(exc).removeprefix(f"{sc.file}: ")
            raise HilError(f"{sc.file}: variants.{name}: {msg}") from None
        out.print(f"[green]ok[/]: variant {escape(name)} — {len(vgraph.nodes)} nodes, "
                  f"{len(vgraph.connections)} connections")
    for warning in scenario_warnings(sc):
        console.print(f"[yellow]warning:[/] {escape(warning)}", highlight=False, soft_wrap=True)
    out.print(f"[green]ok[/]: {escape(sc.file)} — {len(graph.nodes)} nodes, "
              f"{len(graph.connections)} connections")
    out.print(graph.describe(), markup=False)
    return 0


def _scenario_table(name: str) -> tuple[str, type | None, list[tuple[str, ...]]]:
    """Title, schema dataclass and extra rows of one of the scenario's own tables."""
    from hil.scenario import model

    if name == "scenario":
        return "top-level keys of a scenario file", model.ScenarioHeader, []
    if name == "reference":
        return "[reference]: the path the target follows", model.ReferenceSpec, []
    if name == "metrics":
        return "[metrics]: what is scored, from the trace", model.MetricsSpec, []
    if name == "outputs":
        return "[outputs]: files to write", model.OutputsSpec, []
    if name == "disturbances":
        return ("[[disturbances]]: events on the time line (other keys go to the component "
                "that handles the kind)", model.Disturbance, [])
    return ("[variants.NAME]: comparison runs, same seed", None,
            [("NAME", "a table", "(none)", "-", 'Each key is a dotted scenario key with its '
              'value, e.g. "plant.body" = "rod"; run after the main scenario and compared '
              'with it (variant_vs_main_pct in the JSON).')])


def _cmd_params(type_name: str) -> int:
    """The scenario keys of one component or scenario table: name, type, default, unit, line."""
    from hil.schema import field_docs

    if type_name in SCENARIO_TABLES:
        title, cls, extra = _scenario_table(type_name)
        rows = extra + ([] if cls is None else [r for r in field_docs(cls) if r[0] != "params"])
    else:
        kinds = [k for k in ("plants", "devices", "estimators", "fusers", "controllers", "tasks")
                 if type_name in registry.names(k)]
        if not kinds:
            known = sorted({n for k in registry.KINDS if k != "links" for n in registry.names(k)}
                           | set(SCENARIO_TABLES))
            raise UserError(f"hil list --params: no component type or scenario table "
                            f"{type_name!r}{registry.unknown_name_hint(type_name, known)}")
        factory = registry.load(kinds[0], type_name)
        title = f"{type_name} ({kinds[0][:-1]}): keys of its scenario table"
        rows = [("type", "a string", repr(type_name), "-", "registry name of the component"),
                *field_docs(factory.Params)]
    out.print(f"[bold]{escape(title)}[/]")
    for key, hint, default, unit, desc in rows:  # one key per block: readable at any width
        unit_txt = f", unit {unit}" if unit and unit != "-" else ""
        out.print(f"  [bold cyan]{escape(key)}[/]  {escape(hint)}, default {escape(default)}"
                  f"{escape(unit_txt)}", highlight=False)
        if desc:
            out.print(Padding(escape(desc), (0, 0, 0, 6)), highlight=False)
    return 0


def _cmd_scenarios() -> int:
    """The scenario files that `hil run NAME` finds, with their descriptions."""
    import tomllib

    from hil.scenario.loader import scenario_dirs

    out.print("[bold]scenarios[/] (hil run NAME, hil validate NAME)")
    seen: set[str] = set()
    for d in scenario_dirs():
        for f in sorted(d.glob("*.toml")) if d.is_dir() else []:
            if f.stem in seen:
                continue  # ./scenarios shadows the project's own
            seen.add(f.stem)
            try:
                desc = str(tomllib.loads(f.read_text()).get("description", ""))
            except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                desc = f"(cannot read: {exc})"
            out.print(f"  [bold cyan]{escape(f.stem)}[/]  [dim]{escape(str(f))}[/]",
                      highlight=False)
            out.print(Padding(escape(desc), (0, 0, 0, 6)), highlight=False)
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from hil.paths import BUILTIN
    from hil.scenario.loader import scenario_dirs

    if args.params:
        return _cmd_params(args.params)
    if args.what == "scenarios":
        return _cmd_scenarios()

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
    out.print(f"scenarios: {', '.join(found)} (hil list scenarios)")
    return 0


def _plugin(group: str, name: str | None, args: list[str], command: str = "") -> int:
    known = registry.names(group)
    command = command or group
    if not name or name in ("-h", "--help"):
        out.print(f"hil {command}: one of {', '.join(known) or 'none'}")
        return 0 if name else 2
    return int(registry.load(group, name, what=f"hil {command} target")(args) or 0)


def _bench_help() -> int:
    """Every registered bench with the first line of its module's docstring."""
    table = Table(title="hil bench GROUP|NAME \\[options]: benchmarks that print figures "
                  "(`hil bench NAME --help` for a bench's options)", title_justify="left")
    table.add_column("name", style="bold")
    table.add_column("what it measures")
    for name in registry.names("bench"):
        ep = registry.entry_point("bench", name)
        try:
            module = importlib.import_module(ep.module)
            doc = (module.__doc__ or "").strip().splitlines()
            desc = doc[0] if doc else ""
        except ImportError as exc:
            desc = f"(cannot be imported: {exc})"
        table.add_row(name, escape(desc))
    groups = sorted({n.split(".")[0] for n in registry.names("bench")})
    out.print(table)
    out.print(f"groups (run every bench in them): {', '.join(groups)}", markup=False)
    return 0


def _cmd_bench(target: str | None, args: list[str]) -> int:
    if target in ("-h", "--help"):
        return _bench_help()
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
        if argv and argv[0] in ("serve", "bench", "calibrate"):
            target = argv[1] if len(argv) > 1 else None
            if argv[0] == "serve":
                return _plugin("serve", target, argv[2:])
            if argv[0] == "calibrate":
                return _plugin("calibrations", target, argv[2:], "calibrate")
            return _cmd_bench(target, argv[2:])
        args = _parser().parse_args(argv)
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "validate":
            return _cmd_validate(args)
        if args.command == "view":
            return dashboard.cmd_view(args, _echo)
        return _cmd_list(args)
    except HilError as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception:  # internal error: show the traceback, exit 1
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
