"""``hil bench thesis.scenarios``: every thesis scenario, run and judged against the thesis.

The claims live in a data file (``scenarios/data/thesis.toml``), one ``[[claim]]`` each:

    [[claim]]
    scenario = "ch4-infinity"                 # a scenario name or file
    experiment = "∞ path, LGPR 300 samples: RMSE cycle 3"
    thesis = "5.4 px"                         # the thesis's figure, as text
    ours = "{metrics.pixel_error_rmse_px_cycle3}"
    unit = "px"
    holds = "<= 5.4"                          # the comparison the issue asks for

``ours`` is arithmetic (+ - * /, numbers, parentheses, max(), min()) over ``{dotted.keys}`` of
the run's JSON (``hil run --json``: ``metrics``, ``estimators.NAME``,
``comparisons.VARIANT.metrics``...); a key may itself hold dots
(``metrics.target1.final_pixel_error_px``). Each scenario runs once with its variants, every
claim on it is judged on that run, and the bench writes a Markdown table (experiment | thesis |
ours | holds?) and one PNG per scenario (the task's trajectory against its goal, and its error
over time with the cycles marked). ``--readme`` replaces the table between the README's
``<!-- thesis-table -->`` markers: it is regenerated, never edited by hand.
``--quick`` runs each scenario with its own ``[quick]`` overrides (``hil run --quick``; a smoke
run: its figures are not the thesis comparison and never go into the README).
A ``[[calibration]]`` entry (``name``, ``file``, ``scenarios``) names a ``hil calibrate NAME``
that those scenarios load: when its file is missing (a fresh machine) the bench runs it first,
in the file's order, unless ``--quick`` or ``--no-calibrate``.
``--jobs N`` runs N scenarios at a time, each in its own process (a run depends only on its
scenario and seed, so the documents are those of one at a time, bit for bit).
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import operator
import re
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil import registry
from hil.errors import HilError

DEFAULT_CLAIMS = "scenarios/data/thesis.toml"
MARKER_START, MARKER_END = "<!-- thesis-table -->", "<!-- /thesis-table -->"
_HOLDS = re.compile(r"^\s*(<=|>=|<|>)\s*(-?[0-9.]+(?:e-?[0-9]+)?)\s*$")
_COMPARE: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le, ">=": operator.ge, "<": operator.lt, ">": operator.gt}
_FUNCTIONS: dict[str, Callable[[list[float]], float]] = {"max": max, "min": min}
_BINARY: dict[type, Callable[[float, float], float]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Div: operator.truediv}


@dataclass(frozen=True)
class Claim:
    """One row of the table: a thesis figure, our expression for it, and the test it must pass."""

    scenario: str
    experiment: str
    thesis: str
    ours: str
    unit: str = ""
    holds: str = ""
    note: str = ""


@dataclass(frozen=True)
class Calibration:
    """A ``hil calibrate`` run that writes ``file`` (relative to the working folder), which
    ``scenarios`` load."""

    name: str
    file: str
    scenarios: tuple[str, ...]


@dataclass(frozen=True)
class Claims:
    """The claims file's rows."""

    claims: tuple[Claim, ...]
    file: str
    calibrations: tuple[Calibration, ...] = ()


def load_claims(path: str | Path) -> Claims:
    """Read and check the claims file (each error names the file, the row and the key)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise HilError(f"{p}: cannot read the claims file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise HilError(f"{p}: not valid TOML ({exc})") from None
    unknown = set(data) - {"claim", "calibration"}
    if unknown:
        raise HilError(f"{p}: unknown table(s) {sorted(unknown)}; expected [[claim]] and "
                       "[[calibration]] only")
    keys = set(Claim.__dataclass_fields__)
    rows = []
    for i, row in enumerate(data.get("claim", [])):
        where = f"{p}: claim {i + 1}"
        if not isinstance(row, dict):
            raise HilError(f"{where}: expected a table")
        if set(row) - keys:
            raise HilError(f"{where}: unknown key(s) {sorted(set(row) - keys)}; known: "
                           f"{', '.join(sorted(keys))}")
        for need in ("scenario", "experiment", "thesis", "ours"):
            if not isinstance(row.get(need), str) or not row[need]:
                raise HilError(f"{where}: '{need}' must be a non-empty string")
        claim = Claim(**row)
        if claim.holds and not _HOLDS.match(claim.holds):
            raise HilError(f"{where}: holds = {claim.holds!r}; expected '<= N', '>= N', "
                           "'< N' or '> N'")
        _parse(claim.ours, where)
        rows.append(claim)
    return Claims(tuple(rows), str(p), _calibrations(data.get("calibration", []), p))


def _calibrations(entries: Any, p: Path) -> tuple[Calibration, ...]:
    """The ``[[calibration]]`` entries, checked."""
    out = []
    for i, row in enumerate(entries if isinstance(entries, list) else [entries]):
        where = f"{p}: calibration {i + 1}"
        if not isinstance(row, dict) or set(row) != {"name", "file", "scenarios"}:
            raise HilError(f"{where}: expected a table with name, file and scenarios")
        if not (isinstance(row["name"], str) and row["name"] and isinstance(row["file"], str)
                and row["file"] and isinstance(row["scenarios"], list)
                and all(isinstance(x, str) for x in row["scenarios"])):
            raise HilError(f"{where}: name and file must be non-empty strings, scenarios a "
                           "list of scenario names")
        out.append(Calibration(row["name"], row["file"], tuple(row["scenarios"])))
    return tuple(out)


def run_missing_calibrations(calibrations: tuple[Calibration, ...], names: list[str],
                             say: Callable[[str], None]) -> None:
    """``hil calibrate NAME --out FILE`` for each calibration a selected scenario needs whose
    file does not exist yet; a failure is said and left to the scenario's row."""
    for cal in calibrations:
        if not set(cal.scenarios) & set(names) or Path(cal.file).exists():
            continue
        say(f"{cal.file} is missing: running hil calibrate {cal.name} first (for "
            f"{', '.join(cal.scenarios)})")
        try:
            code = registry.load("calibrations", cal.name, what="hil calibrate target")(
                ["--out", cal.file])
        except HilError as exc:
            code = str(exc)
        if code:
            say(f"hil calibrate {cal.name} failed ({code}): its scenarios will say so")


# -- the expressions ---------------------------------------------------------------------------
def _parse(expr: str, where: str) -> tuple[ast.expr, list[str]]:
    """``{key}`` placeholders -> names k0, k1...; the AST, checked to be plain arithmetic."""
    keys: list[str] = []

    def name(m: re.Match[str]) -> str:
        keys.append(m.group(1))
        return f"k{len(keys) - 1}"

    text = re.sub(r"\{([^{}]+)\}", name, expr)
    try:
        tree = ast.parse(text, mode="eval").body
    except SyntaxError:
        raise HilError(f"{where}: ours = {expr!r} is not an arithmetic expression") from None
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            if not (isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS
                    and node.args and not node.keywords):
                raise HilError(f"{where}: ours = {expr!r}: the only functions are "
                               f"{', '.join(_FUNCTIONS)} of one or more values")
        elif not isinstance(node, ast.BinOp | ast.UnaryOp | ast.Constant | ast.Name
                            | ast.operator | ast.unaryop | ast.Load):
            raise HilError(f"{where}: ours = {expr!r}: only numbers, {{keys}}, + - * /, "
                           f"parentheses and {', '.join(_FUNCTIONS)} are allowed")
        if isinstance(node, ast.BinOp) and type(node.op) not in _BINARY:
            raise HilError(f"{where}: ours = {expr!r}: only + - * / are allowed")
    return tree, keys


def lookup(doc: Any, key: str) -> float:
    """A number from the run's JSON by dotted key; at each level the longest matching name wins
    (metric names hold dots). NaN when absent or null (a figure the run could not compute)."""
    parts = key.split(".")
    node = doc
    i = 0
    while i < len(parts):
        if not isinstance(node, dict):
            return math.nan
        for j in range(len(parts), i, -1):
            name = ".".join(parts[i:j])
            if name in node:
                node, i = node[name], j
                break
        else:
            return math.nan
    return float(node) if isinstance(node, int | float) and not isinstance(node, bool) \
        else math.nan


def evaluate(expr: str, doc: dict[str, Any]) -> float:
    """The value of ``ours`` on a run's JSON (NaN if a key is missing or a division by 0)."""
    tree, keys = _parse(expr, "claim")
    values = [lookup(doc, k) for k in keys]

    def ev(node: ast.expr) -> float:
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return values[int(node.id[1:])]
        if isinstance(node, ast.Call):
            assert isinstance(node.func, ast.Name)
            args = [ev(a) for a in node.args]
            return math.nan if not all(map(math.isfinite, args)) else _FUNCTIONS[node.func.id](args)
        if isinstance(node, ast.UnaryOp):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        assert isinstance(node, ast.BinOp)
        a, b = ev(node.left), ev(node.right)
        if isinstance(node.op, ast.Div) and b == 0:
            return math.nan
        return _BINARY[type(node.op)](a, b)

    return ev(tree)


def verdict(value: float, holds: str) -> str:
    """'yes' / 'NO' for a claim's test, '-' when it has none, 'n/a' when not computed."""
    if not holds:
        return "-"
    if not math.isfinite(value):
        return "n/a"
    m = _HOLDS.match(holds)
    assert m is not None
    return "yes" if _COMPARE[m.group(1)](value, float(m.group(2))) else "NO"


def _fmt(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "not computed"
    if value == int(value) and not unit:  # a count (targets reached)
        return str(int(value))
    digits = 3 if abs(value) < 10 else 1
    return f"{value:.{digits}f} {unit}".strip()


# -- running ---------------------------------------------------------------------------------
def run_scenario_doc(name: str, quick: bool, png: Path | None) -> dict[str, Any]:
    """Run one scenario with its variants; its JSON document, and its figure if asked."""
    from hil.run import run_with_variants
    from hil.scenario import load

    sc = load(name, [], quick=quick)
    main, variants = run_with_variants(sc, overrides=("--quick",) * quick)
    if png is not None:
        runs = {"main": (sc, main.table)} | {n: (sc.variants[n], r.table)
                                             for n, r in variants.items()}
        plot_thesis_run(png, sc, runs, main.path_mm)
    doc: dict[str, Any] = json.loads(main.to_json())
    return doc


def _scenario_job(name: str, quick: bool, png: Path) -> tuple[dict[str, Any] | str, float]:
    """`run_scenario_doc` in a worker process: its document, or the first line of the
    `HilError` that stopped it (e.g. a calibration file not made yet), and its wall seconds."""
    t0 = time.perf_counter()
    try:
        return run_scenario_doc(name, quick, png), time.perf_counter() - t0
    except HilError as exc:
        return str(exc).splitlines()[0], time.perf_counter() - t0


def plot_thesis_run(out: Path, sc: Any, runs: dict[str, tuple[Any, Any]],
                    path_mm: np.ndarray) -> None:
    """Trajectory against the goal, and the task's error over time with the cycles marked.

    ``runs``: name -> (its scenario, its trace); a variant may pursue another task (then it is
    drawn only if its error has the main run's unit)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil import registry

    fig, (ax_path, ax_err) = plt.subplots(1, 2, figsize=(13, 4.8))
    drawn = ""
    for i, (name, (scen, table)) in enumerate(runs.items()):
        spec = scen.task
        task = registry.load("tasks", spec.type if spec is not None else "path")
        s = task.series(table, spec.params if spec is not None else None) if table else None
        if s is None or (drawn and s.unit != drawn):
            continue
        drawn = s.unit
        t = np.asarray(table["t_s"])
        pixels = s.actual.shape[1] == 2
        a, b = (0, 1) if pixels else _plane(path_mm if len(path_mm) else s.actual)
        if i == 0:
            ref = path_mm if (len(path_mm) and not pixels) else s.goal
            ax_path.plot(ref[:, a], ref[:, b], "k--", lw=1, label="goal")
        ax_path.plot(s.actual[:, a], s.actual[:, b], lw=1.1, label=name)
        ax_err.plot(t, s.error, lw=1, label=name)
        if i == 0 and "target.cycle" in table:
            cycle = np.asarray(table["target.cycle"])
            for k in np.flatnonzero(np.diff(cycle) > 0):
                ax_err.axvline(t[k + 1], color="grey", lw=0.8, ls=":")
        axes = "uv" if pixels else "xyz"
        unit = s.unit
        ax_path.set(xlabel=f"{axes[a]} ({unit})", ylabel=f"{axes[b]} ({unit})",
                    title="true trajectory against the goal")
        ax_err.set(xlabel="t (s)", ylabel=f"{s.what} ({unit})",
                   title=f"{s.what} on ground truth (dotted: a new cycle)")
        if pixels:
            ax_path.invert_yaxis()
    if not drawn:
        plt.close(fig)
        return
    ax_path.set_aspect("equal", adjustable="datalim")
    for ax in (ax_path, ax_err):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{sc.name} (seed {sc.seed}): {sc.description}", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)


def _plane(points: np.ndarray) -> tuple[int, int]:
    spread = np.ptp(points, axis=0) if len(points) else np.ones(3)
    a, b = sorted(int(i) for i in np.argsort(spread)[-2:])
    return a, b


def table_markdown(claims: Claims, docs: dict[str, dict[str, Any] | str], quick: bool) -> str:
    """The Markdown table; a scenario that could not run shows why on each of its rows."""
    lines = ["| experiment | scenario | thesis | ours | test | holds? |",
             "|---|---|---|---|---|---|"]
    for c in claims.claims:
        doc = docs.get(c.scenario)
        if isinstance(doc, dict):
            value = evaluate(c.ours, doc)
            ours, ok = _fmt(value, c.unit), verdict(value, c.holds)
        else:
            ours, ok = f"not run: {doc or 'not selected'}", "n/a"
        note = f" ({c.note})" if c.note else ""
        lines.append(f"| {c.experiment}{note} | `{c.scenario}` | {c.thesis} | {ours} | "
                     f"{c.holds or '-'} | {ok} |")
    head = ("Smoke run (`--quick`): shortened scenarios, NOT the thesis comparison.\n\n"
            if quick else "")
    return head + "\n".join(lines) + "\n"


def replace_between_markers(text: str, table: str, file: str) -> str:
    """The README text with the table between its markers (both must be there, in order)."""
    start, end = text.find(MARKER_START), text.find(MARKER_END)
    if start < 0 or end < start:
        raise HilError(f"{file}: expected the markers {MARKER_START} and {MARKER_END} (in this "
                       "order) around the thesis table")
    return text[:start + len(MARKER_START)] + "\n" + table + text[end:]


def main(argv: list[str]) -> int:
    """Run the thesis scenarios, print and write the table (a bench: it exits 0 whatever holds;
    the table says what does not)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    ap = argparse.ArgumentParser(prog="hil bench thesis.scenarios", description=(
        "Run every thesis scenario of the claims file and judge our figures against the "
        "thesis's: a Markdown table plus one PNG per scenario."))
    ap.add_argument("--claims", default=DEFAULT_CLAIMS, help="claims file (TOML)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: each scenario with its [quick] overrides")
    ap.add_argument("--only", nargs="+", metavar="SCENARIO", help="run only these scenarios "
                    "(the table takes the others from their JSON in --out, if there)")
    ap.add_argument("--out", default="", help="folder for the table and PNGs (default "
                    "docs/thesis, or out/thesis-quick with --quick)")
    ap.add_argument("--readme", default="", metavar="FILE",
                    help="also put the table between the markers in FILE (not with --quick)")
    ap.add_argument("--no-calibrate", action="store_true",
                    help="do not run the [[calibration]]s whose file is missing")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="scenarios run at a time, one process each (default 1; the results "
                    "are the same)")
    args = ap.parse_args(argv)
    if not 1 <= args.jobs <= 64:
        raise HilError(f"--jobs {args.jobs}: expected 1..64 processes")
    console = Console()
    claims = load_claims(args.claims)
    if args.readme and args.quick:
        raise HilError("--readme: a --quick run is not the thesis comparison; run without "
                       "--quick to update the README")
    if args.readme:  # checked now, so that an hour of runs is not lost to a missing marker
        replace_between_markers(Path(args.readme).read_text(), "", args.readme)
    names = list(dict.fromkeys(c.scenario for c in claims.claims))
    if args.only:
        missing = sorted(set(args.only) - set(names))
        if missing:
            raise HilError(f"--only: no claim on {missing}; known: {', '.join(names)}")
        names = [n for n in names if n in args.only]
    if not (args.quick or args.no_calibrate):
        run_missing_calibrations(claims.calibrations, names,
                                 lambda text: console.print(text, highlight=False))
    out = Path(args.out or ("out/thesis-quick" if args.quick else "docs/thesis"))
    docs: dict[str, dict[str, Any] | str] = {}
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with Progress(TextColumn("[bold]{task.description}[/]"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} scenarios"), TimeElapsedColumn(),
                  console=console) as bar:
        task = bar.add_task("thesis scenarios", total=len(names))

        def done(name: str, result: dict[str, Any] | str, wall_s: float) -> None:
            docs[name] = result
            if isinstance(result, dict):
                (out / f"{name}.json").write_text(json.dumps(result, indent=1, sort_keys=True))
            else:  # e.g. a calibration file not made yet: say so in the row
                console.print(f"[yellow]{name}: not run:[/] {result}", highlight=False)
            bar.advance(task)
            if not console.is_terminal:  # a log file shows no bar: one line per scenario
                console.print(f"[{len(docs)}/{len(names)}] {name}: {wall_s:.0f} s "
                              f"({time.perf_counter() - t0:.0f} s)", highlight=False)

        if args.jobs == 1:
            for name in names:
                bar.update(task, description=f"thesis: {name}")
                done(name, *_scenario_job(name, args.quick, out / f"{name}.png"))
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            bar.update(task, description=f"thesis: {len(names)} scenarios, {args.jobs} at a time")
            with ProcessPoolExecutor(args.jobs,
                                     mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(_scenario_job, name, args.quick, out / f"{name}.png"):
                           name for name in names}
                for future in as_completed(futures):
                    done(futures[future], *future.result())
    if args.only:  # the other rows: from this folder's JSON of an earlier full run, if any
        for name in dict.fromkeys(c.scenario for c in claims.claims):
            earlier = out / f"{name}.json"
            if name not in docs and earlier.exists():
                docs[name] = json.loads(earlier.read_text())
    md = table_markdown(claims, docs, args.quick)
    out.mkdir(parents=True, exist_ok=True)
    (out / "thesis.md").write_text(
        f"# Thesis figures against ours\n\nWritten by `hil bench thesis.scenarios"
        f"{' --quick' if args.quick else ''}` from `{claims.file}`; "
        f"one PNG per scenario beside this file.\n\n{md}")
    console.print(md, markup=False, highlight=False)
    console.print(f"{len(names)} scenarios in {time.perf_counter() - t0:.0f} s; table and PNGs "
                  f"-> {out}/")
    if args.readme:
        readme = Path(args.readme)
        readme.write_text(replace_between_markers(readme.read_text(), md, args.readme))
        console.print(f"table -> {args.readme}")
    failed = 0
    for c in claims.claims:
        doc = docs.get(c.scenario)
        failed += isinstance(doc, dict) and verdict(evaluate(c.ours, doc), c.holds) == "NO"
    console.print(f"claims that do not hold: {failed} of {len(claims.claims)}")
    return 0
