"""Do the committed results still describe the code? Headline numbers, fresh run vs committed.

    python -m experiments.check [NAME ...] [--fresh DIR] [--quick]

An experiment module may declare `HEADLINES`: a dict mapping a path into its JSON to an
absolute tolerance (in the value's unit). A path is dotted keys, integer list indices counting
from 0 (negative from the end), e.g. "gamma_sweep.min_clearance.3"; a key that itself holds
dots ("goal rate (2 cm, held 0.1 s)") is matched whole, the longest key first. A headline's
value is a number (|fresh - committed| <= tolerance), or a string, boolean or null (equal).

For each NAME (default: every experiment of `jaxdmp.cli.EXPERIMENTS` with HEADLINES) the check
runs the full experiment into a temporary folder (`jaxdmp experiment NAME`, a child process),
or reads DIR/NAME/NAME.json with `--fresh DIR` (the output of `jaxdmp experiment all --out
DIR`), and compares every headline with experiments/results/NAME/NAME.json (a module's
`RESULT_JSON` names another file). It prints a table (path, committed, fresh, tolerance, ok)
and exits 1 on any mismatch, a missing value or a failed run. Run it before committing
results (DEVELOPERS.md).

`--quick` runs the experiments in `--quick` mode: their numbers are not the committed full
run's, so only that every headline path still resolves, to a value of the committed kind, is
checked (a smoke run of the headlines, not of the results).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

__all__ = ["Row", "Missing", "OutOfRange", "compare", "headlines", "lookup", "main", "table"]


class Missing(LookupError):
    """A headline path that does not resolve in a JSON."""


class OutOfRange(Missing):
    """A headline path whose list index is past the list's end (a --quick run's lists are
    shorter: its sweeps and histories have fewer entries)."""


def lookup(data, path: str):
    """The value at `path` (dotted keys and integer list indices) in nested dicts / lists.

    At a dict the longest run of the path's remaining dot-separated parts that is a key is
    taken (keys may hold dots); at a list the next part must be an integer index. Raises
    `Missing` naming the part that does not resolve.
    """
    parts = path.split(".")
    node, i = data, 0
    while i < len(parts):
        if isinstance(node, dict):
            for j in range(len(parts), i, -1):
                key = ".".join(parts[i:j])
                if key in node:
                    node, i = node[key], j
                    break
            else:
                raise Missing(f"{path}: no key {parts[i]!r} at {'.'.join(parts[:i]) or 'top'}"
                              f" (keys: {', '.join(map(str, list(node)[:8]))}"
                              f"{', ...' if len(node) > 8 else ''})")
        elif isinstance(node, list):
            try:
                index = int(parts[i])
            except ValueError:
                raise Missing(f"{path}: {parts[i]!r} is not a list index "
                              f"at {'.'.join(parts[:i])}") from None
            if not -len(node) <= index < len(node):
                raise OutOfRange(f"{path}: index {index} out of range (length {len(node)}) at "
                              f"{'.'.join(parts[:i])}")
            node, i = node[index], i + 1
        else:
            raise Missing(f"{path}: {'.'.join(parts[:i])} is a {type(node).__name__}, not a "
                          "dict or list")
    return node


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Row:
    """One headline: committed and fresh values (None where absent), tolerance, verdict."""

    path: str
    committed: object
    fresh: object
    tolerance: float
    ok: bool
    note: str = ""


def _kind(v) -> str:
    return "number" if _is_number(v) else type(v).__name__


def _agree(committed, fresh, tolerance: float, quick: bool) -> tuple[bool, str]:
    """(ok, why not) for two headline values."""
    if isinstance(committed, (dict, list)) or isinstance(fresh, (dict, list)):
        return False, "not a scalar: point the path at a number"
    if quick:  # sizes differ from the full run: only the kind of value is checked
        if committed is None or fresh is None or _kind(committed) == _kind(fresh):
            return True, ""
        return False, f"{_kind(committed)} became {_kind(fresh)}"
    if _is_number(committed) and _is_number(fresh):
        if not (math.isfinite(committed) and math.isfinite(fresh)):
            return committed == fresh, ""
        diff = abs(fresh - committed)
        return diff <= tolerance, "" if diff <= tolerance else f"off by {diff:.3g}"
    if _kind(committed) != _kind(fresh):
        return False, f"{_kind(committed)} became {_kind(fresh)}"
    return committed == fresh, ""


def compare(committed: dict, fresh: dict, heads: dict, quick: bool = False) -> list[Row]:
    """One `Row` per headline path of `heads` ({path: absolute tolerance}); a path missing in
    either JSON is a failed row (its value None, the note says where). `quick`: values are not
    compared, only that each path resolves to a value of the same kind (or, in the fresh JSON,
    to a list index past a shorter list's end)."""
    rows = []
    for path, tol in heads.items():
        values, notes, short = [], [], False
        for which, data in (("committed", committed), ("fresh", fresh)):
            try:
                values.append(lookup(data, path))
            except Missing as err:
                values.append(None)
                notes.append(f"missing in {which}: {err}")
                short = quick and which == "fresh" and isinstance(err, OutOfRange)
        if notes:
            ok = short and len(notes) == 1
            rows.append(Row(path, *values, float(tol), ok,
                            "the quick run's list is shorter" if ok else "; ".join(notes)))
            continue
        ok, note = _agree(*values, float(tol), quick)
        rows.append(Row(path, *values, float(tol), ok, note))
    return rows


def _fmt(v) -> str:
    if _is_number(v) and not isinstance(v, int):
        return f"{v:.6g}"
    return json.dumps(v) if isinstance(v, str) or v is None else str(v)


def table(name: str, rows: list[Row]) -> str:
    """The rows as a Markdown table headed by the experiment's name."""
    head = ("path", "committed", "fresh", "tolerance", "ok")
    cells = [(r.path, _fmt(r.committed), _fmt(r.fresh), f"{r.tolerance:g}",
              ("ok" if r.ok else "MISMATCH") + (f" ({r.note})" if r.note else ""))
             for r in rows]
    widths = [max(len(h), *(len(c[k]) for c in cells)) if cells else len(h)
              for k, h in enumerate(head)]
    line = lambda c: "| " + " | ".join(f"{v:<{w}}" for v, w in zip(c, widths)) + " |"  # noqa: E731
    return "\n".join([f"## {name}", line(head), "|" + "|".join("-" * (w + 2) for w in widths)
                      + "|", *map(line, cells)])


def headlines(name: str) -> dict:
    """experiments.NAME's HEADLINES ({} where it declares none)."""
    return dict(getattr(importlib.import_module(f"experiments.{name}"), "HEADLINES", {}))


def _load(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None


def main(argv=None) -> int:
    from experiments._common import result_json
    from jaxdmp.cli import EXPERIMENTS, experiments_table, run_experiments

    p = argparse.ArgumentParser(prog="python -m experiments.check",
                                description=__doc__.strip().splitlines()[0])
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="experiments to check (default: every one with HEADLINES)")
    p.add_argument("--fresh", default=None, metavar="DIR",
                   help="read DIR/NAME/NAME.json instead of running the experiments")
    p.add_argument("--quick", action="store_true",
                   help="run in --quick mode and check only that the headline paths resolve")
    args = p.parse_args(argv)
    unknown = [n for n in args.names if n not in EXPERIMENTS]
    if unknown:
        p.error(f"unknown experiment(s) {', '.join(unknown)}; known: {', '.join(EXPERIMENTS)}")
    if args.fresh and args.quick:
        p.error("--quick runs the experiments; --fresh reads finished ones: give one")
    names = args.names or [n for n in EXPERIMENTS if headlines(n)]
    bad = [n for n in names if not headlines(n)]
    if bad:
        p.error(f"no HEADLINES in experiments {', '.join(bad)}")

    with tempfile.TemporaryDirectory(prefix="experiments_check_") as tmp:
        root, runs = Path(args.fresh or tmp), {}
        if not args.fresh:
            ran = run_experiments(names, str(root), args.quick)
            print(experiments_table(ran) + "\n")
            runs = {n: rc for n, rc, _ in ran}
        failed = []
        for name in names:
            file = result_json(name)
            committed = _load(RESULTS / name / file)
            fresh = _load(root / name / file)
            if runs.get(name, 0) != 0 or committed is None or fresh is None:
                why = (f"the run failed (return code {runs[name]})" if runs.get(name, 0)
                       else f"no {RESULTS / name / file}" if committed is None
                       else f"no {root / name / file}")
                print(f"## {name}\n{why}\n")
                failed.append(name)
                continue
            rows = compare(committed, fresh, headlines(name), quick=args.quick)
            print(table(name, rows) + "\n")
            if not all(r.ok for r in rows):
                failed.append(name)
    print(f"{len(names) - len(failed)} of {len(names)} experiments "
          + ("resolve every headline" if args.quick else "agree with the committed results")
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
