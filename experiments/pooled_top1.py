"""Top-1 hypotheses pooled over the folds of a leave-one-object-out sweep.

    python experiments/pooled_top1.py SWEEP_DIR [SWEEP_DIR ...]

Per category: views whose top-1 hypothesis is correct / views with a hypothesis, summed over the folds'
``evaluate/metrics.json`` (``tp`` and ``tp + fp`` of ``top1``), one column per sweep directory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def pooled(sweep: Path) -> dict[str, tuple[int, int]]:
    out: dict[str, tuple[int, int]] = {}
    for metrics in sorted(sweep.glob("*/evaluate/metrics.json")):
        for cat, m in json.loads(metrics.read_text())["categories"].items():
            tp, n = out.get(cat, (0, 0))
            out[cat] = (tp + m["top1"]["tp"], n + m["top1"]["tp"] + m["top1"]["fp"])
    return out


def main() -> None:
    sweeps = [Path(a) for a in sys.argv[1:]]
    if not sweeps:
        raise SystemExit(__doc__)
    tables = [pooled(s) for s in sweeps]
    cats = sorted({c for t in tables for c in t})
    print("| category | " + " | ".join(str(s) for s in sweeps) + " |")
    print("|---" * (len(sweeps) + 1) + "|")
    for c in cats + ["all"]:
        cells = []
        for t in tables:
            tp, n = (sum(v[0] for v in t.values()), sum(v[1] for v in t.values())) if c == "all" else t.get(c, (0, 0))
            cells.append(f"{tp} / {n}")
        print(f"| {c} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
