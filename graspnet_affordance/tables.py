"""The results tables of README.md and docs/, written from committed artefacts, never typed by hand.

A Markdown file marks each generated table with an opening comment naming it and a closing one:

    <!-- table: scale -->
    | ... the table ... |
    <!-- end table -->

:data:`TABLES` maps each name to the function that renders it from the JSON artefacts under ``docs/figures``
(each written by the command its section documents). ``python -m graspnet_affordance.tables --write``
rewrites every marked table in place; ``--check`` (and ``tests/test_tables.py``) fails when a file's table is
not what its artefact gives.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

__all__ = ["TABLES", "render", "sync", "marked_files", "main"]

BLOCK = re.compile(r"(<!-- table: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- end table -->)", re.S)


def _load(root: Path, rel: str):
    path = root / "docs" / "figures" / rel
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the artefact of a generated table is missing (see the section's command)")
    return json.loads(path.read_text())


def _f(v, digits: int = 2) -> str:
    """A number as the tables print it: fixed digits, '-' for a missing or non-finite one."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def scale_table(root: Path) -> str:
    """Categorisation's cost against the number of objects, exhaustive and screened (``docs/figures/scale``)."""
    runs = _load(root, "scale/scale.json")
    rows = []
    for r in runs:
        rows.append([str(r["objects"]), r["run"], _f(r["categorize_seconds"], 1), _f(r.get("protograsps_seconds"), 1),
                     f"{r['pairs_aligned']:,} of {r['pairs_aligned'] + r['pairs_pruned']:,}",
                     str(r.get("peak_mib", "-")), _f(r["ari"], 3),
                     "-" if "edges_differing" not in r else str(r["edges_differing"])])
    return _table(["objects", "run", "categorisation s", "proto-grasps s", "pair directions aligned in full",
                   "peak MiB", "ARI", "edges differing from exhaustive"], rows)


def folds_table(root: Path) -> str:
    """Fig. 6.17 at fold 0: ARI against the number of training folds, per data set
    (``docs/figures/categorize_folds_1to9.json``)."""
    data = _load(root, "categorize_folds_1to9.json")
    sets = list(data)
    counts = sorted({int(k) for s in sets for k in data[s]})
    rows = [[str(n)] + [_f(data[s].get(str(n), {}).get("ari"), 3) for s in sets] for n in counts]
    return _table(["training folds"] + [f"ARI, {s}" for s in sets], rows)


TABLES: dict[str, Callable[[Path], str]] = {
    "scale": scale_table,
    "categorize-folds": folds_table,
}


def render(name: str, root: Path) -> str:
    """Table ``name`` as Markdown, from the artefacts under ``root``."""
    if name not in TABLES:
        raise KeyError(f"no generated table {name!r}; known: {', '.join(TABLES)}")
    return TABLES[name](Path(root))


def sync(path: Path, root: Path, write: bool) -> list[str]:
    """The names of the tables in ``path`` that differ from their artefacts (rewritten there when ``write``)."""
    text = Path(path).read_text()
    stale = []

    def fill(m: re.Match) -> str:
        body = render(m["name"], root)
        if body != m["body"]:
            stale.append(m["name"])
        return m.group(1) + body + m.group(4)

    new = BLOCK.sub(fill, text)
    if write and new != text:
        Path(path).write_text(new)
    return stale


def marked_files(root: Path) -> list[Path]:
    """README.md, BENCHMARKS.md and docs/*.md that hold a generated table."""
    candidates = [root / "README.md", root / "BENCHMARKS.md", *sorted((root / "docs").glob("*.md"))]
    return [p for p in candidates if p.is_file() and BLOCK.search(p.read_text())]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write or check the generated tables of README.md and docs/")
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--write", action="store_true", help="rewrite the tables in place (default: check only)")
    args = ap.parse_args(argv)
    bad = {str(p): s for p in marked_files(args.root) if (s := sync(p, args.root, args.write))}
    for path, names in bad.items():
        print(f"{path}: {'rewrote' if args.write else 'stale'}: {', '.join(names)}", file=sys.stderr)
    return 0 if args.write or not bad else 1


if __name__ == "__main__":
    sys.exit(main())
