"""``tables`` task: the paper-table runs of ``evaluate -m experiment=table_*`` as markdown.

Every ``metrics.json`` under ``dir`` (searched recursively) that carries a ``table`` and ``table_row``
label (set by ``conf/row/*.yaml``) becomes one row of its table. The tables, their columns, row labels,
the paper's values and the orderings the paper's numbers show are configuration (``conf/tables.yaml``);
each cell prints the measured value beside the paper's, and each ordering is checked on the measured
values (``✓`` held, ``✗`` failed, ``–`` a row is missing) and listed under its table; a failed one
reads ``expected A < B; does not hold``, since the chain is the paper's order, not the measured one.

Two runs of the same row (e.g. two sweep folders) keep the newest ``metrics.json`` and say so.

Bad input stops with one :class:`~ems_lightning.errors.EMSUserError` line before anything is written:
``out`` that is a folder (or lies under a file) or an existing file without ``overwrite=true``, a
``header`` / ``footer`` that is missing, a folder or not UTF-8 text, an unreadable ``metrics.json``, or
a row whose metric is not a number. A metric a table shows or orders (its ``columns`` and ``orderings``)
must be a number or ``null``; ``null`` and ``NaN`` (which ``evaluate`` writes for a metric it could not
compute) count as missing: an empty cell / ``n/a``, and ``–`` for an ordering through it. ``num_views``
and ``views_without_roots`` must be integers >= 0 (or absent). Other keys of ``metrics.json`` are not
read and may hold anything.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from ..errors import ConfigError, DataError
from ..utils.atomic import atomic_path
from ..utils.checks import config_int, folder_problem


@dataclass
class RowRun:
    table: str
    row: str
    metrics: dict
    path: Path


def _dirs(value) -> list[Path]:
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=True)
    items = value if isinstance(value, list | tuple) else [value]
    if not items or any(not str(v).strip() for v in items):
        raise ConfigError("dir must name at least one folder of evaluate runs")
    return [Path(str(v)) for v in items]


def collect_runs(dirs: list[Path]) -> tuple[dict[tuple[str, str], RowRun], list[str]]:
    """``{(table, row): RowRun}`` of every labelled ``metrics.json`` under ``dirs``, and notes.

    The notes name duplicate runs of a row (the newer is kept) and rows with views that gave no roots
    (``views_without_roots``: those views have no DCD / NDE / FDO, so the row's means skip them).
    """
    runs: dict[tuple[str, str], RowRun] = {}
    notes = []
    seen: set[Path] = set()
    for folder in dirs:
        if not folder.is_dir():
            raise DataError(f"{folder}: not a folder of evaluate runs")
        for path in sorted(folder.rglob("metrics.json")):
            if path.resolve() in seen:  # dir=[X,X/roots]: one file found twice is one run
                continue
            seen.add(path.resolve())
            try:
                metrics = json.loads(path.read_text())
            except (OSError, ValueError) as err:
                raise DataError(f"{path}: unreadable metrics ({err})") from None
            if not isinstance(metrics, dict):  # every metrics.json this project writes is an object
                raise DataError(f"{path}: unreadable metrics (a JSON {type(metrics).__name__}, not an object)")
            if not metrics.get("table"):  # e.g. a training run's metrics.json: not a table row
                continue
            for count in ("num_views", "views_without_roots"):
                _check_count(metrics, count, path)
            key = (str(metrics["table"]), str(metrics.get("table_row")))
            old = runs.get(key)
            if old is not None:
                path_is_newer = path.stat().st_mtime >= old.path.stat().st_mtime
                newer, older = (path, old.path) if path_is_newer else (old.path, path)
                notes.append(f"{key[0]}/{key[1]}: two runs, kept the newer {newer} (not {older})")
                if newer == old.path:
                    continue
            runs[key] = RowRun(key[0], key[1], metrics, path)
    if not runs:
        raise DataError(f"no metrics.json of a table row under {', '.join(map(str, dirs))}")
    for (table, row), run in sorted(runs.items()):
        empty = int(run.metrics.get("views_without_roots") or 0)
        if empty:
            notes.append(
                f"{table}/{row}: {empty} of {run.metrics.get('num_views')} views gave no roots; its DCD, NDE "
                "and FDO are means over the other views (its IoU counts them as 0)"
            )
    return runs, notes


def _check_count(metrics: dict, key: str, path: Path) -> None:
    """``metrics[key]`` is absent, null or an integer >= 0 (a DataError naming ``path`` and ``key``)."""
    value = metrics.get(key)
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise DataError(f"{path}: {key} must be an integer >= 0 or null, got {value!r}")


def _is_metric(value) -> bool:
    """A metric value the tables can show: a number (NaN included) or None; not a bool, string or list."""
    return value is None or (isinstance(value, numbers.Real) and not isinstance(value, bool))


def check_metrics(runs: dict[tuple[str, str], RowRun], tables: dict) -> None:
    """Every metric a table shows or orders is a number or null in each of its rows' ``metrics.json``.

    Raises:
        DataError: naming the ``metrics.json`` and the metric key, e.g. ``.../metrics.json: metric 'iou'
            must be a number or null, got 'abc'``.
    """
    for (table, _), run in sorted(runs.items()):
        spec = tables.get(table) or {}
        keys = list(spec.get("columns") or [])
        keys += [m for ordering in spec.get("orderings") or [] for m in ordering.get("metrics") or []]
        for key in dict.fromkeys(keys):
            value = run.metrics.get(key)
            if not _is_metric(value):
                raise DataError(f"{run.path}: metric '{key}' must be a number or null, got {value!r}")


def _fmt(value, digits: int) -> str:
    if value is None:
        return ""
    if isinstance(value, float) and not math.isfinite(value):
        return "n/a"
    if isinstance(value, int | float):
        text = f"{value:.{digits}g}"
        # a value that rounds up to 10**digits (9999.7 at 4 digits) would print as 1e+04
        return text if "e" not in text or abs(value) < 1 else f"{value:.0f}"
    return str(value)


def _cell(metrics: dict, key: str, digits: int) -> str:
    """``metrics[key]`` as printed: empty when the run has no such key, ``n/a`` when it is stored as null
    (metrics.json writes a NaN, a value that is not defined, as null)."""
    return "n/a" if key in metrics and metrics[key] is None else _fmt(metrics.get(key), digits)


def check_ordering(values: dict[str, float], rows: list[str], better: str) -> bool | None:
    """True when ``values`` of ``rows`` go strictly from best to worst; None when one is missing."""
    seq = [values.get(r) for r in rows]
    if any(v is None or not math.isfinite(v) for v in seq):
        return None
    pairs = list(zip(seq, seq[1:], strict=False))
    return all(a > b for a, b in pairs) if better == "higher" else all(a < b for a, b in pairs)


def render_table(name: str, spec: dict, runs: dict[tuple[str, str], RowRun], digits: int) -> tuple[str, list[dict]]:
    """Markdown of one table and its ordering checks (``[{rows, metric, held, values}]``)."""
    columns = list(spec.get("columns", []))
    better = dict(spec.get("better") or {})
    known = dict(spec.get("rows") or {})
    present = [row for (table, row) in runs if table == name]
    order = [r for r in known if r in present] + sorted(r for r in present if r not in known)
    with_paper = {col for info in known.values() for col in (info.get("paper") or {})}
    head = ["Method"]
    for col in columns:
        arrow = {"higher": " ↑", "lower": " ↓"}.get(better.get(col, ""), "")
        head += [f"{col}{arrow}", "paper"] if col in with_paper else [f"{col}{arrow}"]
    lines = [f"### {spec.get('title', name)}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in order:
        info = known.get(row, {})
        metrics = runs[(name, row)].metrics
        paper = info.get("paper") or {}
        cells = [str(info.get("label", row))]
        for col in columns:
            cells.append(_cell(metrics, col, digits))
            if col in with_paper:
                cells.append(_fmt(paper.get(col), digits))
        lines.append("| " + " | ".join(cells) + " |")
    checks = []
    for ordering in spec.get("orderings") or []:
        rows = list(ordering["rows"])
        for metric in ordering.get("metrics", []):
            values = {r: runs[(name, r)].metrics.get(metric) for r in rows if (name, r) in runs}
            held = check_ordering(values, rows, better.get(metric, "lower"))
            checks.append({"table": name, "rows": rows, "metric": metric, "held": held,
                           "values": values, "note": ordering.get("note", "")})
    if checks:
        lines += ["", "Orderings of the paper's numbers, on the measured values:", ""]
        for c in checks:
            mark = {True: "✓", False: "✗", None: "–"}[c["held"]]
            rel = " > " if better.get(c["metric"], "lower") == "higher" else " < "
            chain = rel.join(
                f"{known.get(r, {}).get('label', r)} ({_cell(c['values'], r, digits)})" for r in c["rows"]
            )
            note = f" — {c['note']}" if c["note"] else ""
            if c["held"] is False:  # the chain is the paper's order, not the measured one
                chain = f"expected {chain}; does not hold"
            lines.append(f"- {mark} {c['metric']}: {chain}{note}")
    n_views = {r: runs[(name, r)].metrics.get("num_views") for r in order}
    counts = set(n_views.values())
    shown = [str(n) for n in sorted(n for n in counts if n is not None)] + ["unknown"] * (None in counts)
    if len(counts) > 1:  # rows over different views do not compare: say which row has which
        shown = [f"{known.get(r, {}).get('label', r)}: {'unknown' if n is None else n}" for r, n in n_views.items()]
    lines += ["", f"Views per row: {', '.join(shown)}."]
    return "\n".join(lines) + "\n", checks


def _markdown_file(cfg, key: str) -> str | None:
    """The text of the ``header`` / ``footer`` file, if one is given.

    Raises:
        DataError: naming the file and ``key`` when it is missing, a folder, unreadable or not UTF-8 text.
    """
    if not cfg.get(key):
        return None
    path = Path(str(cfg[key]))
    if path.is_dir():
        raise DataError(f"{path}: {key} is a folder, not a file")
    if not path.is_file():
        raise DataError(f"{path}: {key} file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise DataError(f"{path}: {key} file is not UTF-8 text (byte {err.start}: {err.reason})") from None
    except OSError as err:
        raise DataError(f"{path}: cannot read the {key} file ({err.strerror or err})") from None
    return text.rstrip() + "\n"


def _tables_config(cfg) -> dict:
    """``cfg.tables`` as a dict of table name → mapping (a ConfigError naming ``tables`` otherwise)."""
    value = cfg.get("tables")
    tables = OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
    if tables is None:
        return {}
    if not isinstance(tables, Mapping) or any(not isinstance(t, Mapping | None) for t in tables.values()):
        raise ConfigError(f"tables must map each table name to its columns, rows and orderings, got {value!r}")
    return {str(name): dict(spec or {}) for name, spec in tables.items()}


def _out_path(cfg) -> Path | None:
    """The ``out`` file, checked before any work: not a folder, not an existing file unless
    ``overwrite=true`` (e.g. the committed ``docs/results.md``), and no file where its folders go."""
    if not cfg.get("out"):
        return None
    out = Path(str(cfg.out))
    if out.is_dir():
        raise ConfigError(f"out: {out} is a folder, not a file")
    if out.exists() and not cfg.get("overwrite", False):
        raise ConfigError(f"out={out} already exists (overwrite=true replaces it)")
    problem = folder_problem(out.absolute().parent)
    if problem:
        raise ConfigError(f"out: {problem} (in {out})")
    return out


def build_markdown(cfg) -> tuple[str, list[dict], list[str]]:
    digits = config_int(cfg.get("digits", 4), "digits", minimum=1)
    tables = _tables_config(cfg)
    header, footer = _markdown_file(cfg, "header"), _markdown_file(cfg, "footer")
    runs, notes = collect_runs(_dirs(cfg.dir))
    check_metrics(runs, tables)
    parts, checks = [], []
    if header:
        parts.append(header)
    names = [t for t in tables if any(table == t for table, _ in runs)]
    names += sorted({table for table, _ in runs if table not in tables})
    for name in names:
        text, table_checks = render_table(name, tables.get(name, {}), runs, digits)
        parts.append(text)
        checks += table_checks
    if notes:
        parts.append("Notes:\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")
    if footer:
        parts.append(footer)
    return "\n".join(parts), checks, notes


def run_tables(cfg) -> dict:
    out = _out_path(cfg)
    markdown, checks, _ = build_markdown(cfg)
    if out is not None:
        try:
            with atomic_path(out) as tmp:
                tmp.write_text(markdown, encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"out: cannot write {out} ({err.strerror or err})") from None
        print(f"wrote {out}")
    print(markdown)
    failed = [c for c in checks if c["held"] is False]
    return {"markdown": markdown, "checks": checks, "failed": failed}
