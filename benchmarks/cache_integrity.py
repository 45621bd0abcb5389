"""What the synthetic cache's verification costs and what it finds (BENCHMARKS.md, "Cache integrity").

    python benchmarks/cache_integrity.py [--out docs/figures/data/cache_integrity.json] [--faults 12]

On the default data set's cache entry (generated first if absent; ``GRASPNET_CACHE``):

* cost: a check at each depth (``sample``: every file's size, the small files' and 64 images' sha256; ``full``:
  every file's sha256), against the run's copy of the entry (the dataset stage of a run that finds the entry
  in its cache), median of 3 after a warm-up (the files in the page cache, as a run that follows another finds
  them);
* faults: a copy of the entry with ``--faults`` files damaged in the ways a disk or a careless edit damages them
  (four bytes flipped in place, a byte appended, a file removed, a stray file added), each on its own, checked
  at both depths: how many each depth detects (the damaged files drawn apart from the sample's own draw);
* the dataset stage of a run that finds the entry (``task=generate``, the whole process, median of 3), of which
  each check's cost is given as a share;
* with ``--regenerate``, one damaged entry generated again by ``load_or_generate`` (its time, and that the
  result is the original byte for byte).
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from graspnet_affordance.io import atomic_write_json
from graspnet_affordance.synthetic.cache import SAMPLED_IMAGES, SMALL_FILES, CacheMismatch, copy_entry, verify_entry
from graspnet_affordance.synthetic.generator import SyntheticSpec, default_cache_dir, load_or_generate


def _median(fn, repeats: int = 3) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _damage(root: Path, rel: str, kind: str) -> None:
    path = root / rel
    if kind != "stray":
        os.chmod(path, 0o644)
    if kind == "flip":
        data = bytearray(path.read_bytes())
        at = len(data) // 2
        data[at:at + 4] = bytes(b ^ 0xFF for b in data[at:at + 4])
        path.write_bytes(bytes(data))
    elif kind == "append":
        path.write_bytes(path.read_bytes() + b"\0")
    elif kind == "remove":
        path.unlink()
    elif kind == "stray":
        (root / "images" / "stray.png").write_bytes(b"\x89PNG")


def _detected(root: Path, depth: str) -> bool:
    try:
        verify_entry(root, depth)
        return False
    except CacheMismatch:
        return True


def costs(entry: Path, scratch: Path) -> dict:
    files = [p for p in entry.rglob("*") if p.is_file()]
    out = {"files": len(files), "megabytes": round(sum(p.stat().st_size for p in files) / 2**20, 1)}
    for depth in ("sample", "full"):
        out[f"verify_{depth}_s"] = round(_median(lambda d=depth: verify_entry(entry, d)), 3)

    def copy():
        target = scratch / "copy"
        shutil.rmtree(target, ignore_errors=True)
        copy_entry(entry, target)

    out["copy_s"] = round(_median(copy), 3)
    for depth in ("sample", "full"):
        out[f"verify_{depth}_share_of_copy"] = round(out[f"verify_{depth}_s"] / out["copy_s"], 3)
    return out


def faults(entry: Path, scratch: Path, n: int, seed: int = 1) -> dict:
    rng = random.Random(f"faults {seed}")  # not the verification's draw (verify_entry's seed 0)
    rels = sorted(p.relative_to(entry).as_posix() for p in entry.rglob("*.png"))
    cases = [("flip", "samples.csv"), ("flip", "dataset.yaml")]
    cases += [(rng.choice(["flip", "flip", "append", "remove"]), rng.choice(rels)) for _ in range(n - 3)]
    cases.append(("stray", "images/stray.png"))
    rows = []
    for kind, rel in cases:
        copy = scratch / "damaged"
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(entry, copy)
        _damage(copy, rel, kind)
        rows.append({"damage": kind, "file": rel, "detected_sample": _detected(copy, "sample"),
                     "detected_full": _detected(copy, "full")})
    sampled = sum(r["damage"] == "flip" and r["file"] not in SMALL_FILES for r in rows)
    return {"cases": rows, "detected_sample": sum(r["detected_sample"] for r in rows),
            "detected_full": sum(r["detected_full"] for r in rows), "damaged": len(rows),
            "images_flipped_in_place": sampled,
            "sample_detection_chance_per_flipped_image": round(SAMPLED_IMAGES / max(len(rels), 1), 5)}


def dataset_stage(cache: Path, scratch: Path) -> float:
    """Seconds of a run's dataset stage that finds the default entry in its cache (``task=generate``: the
    verification at the default depth, the copy, reading it back), the whole process, median of 3."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def run():
        target = scratch / "stage"
        shutil.rmtree(target, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", "task=generate", "progress=false",
                        f"hydra.run.dir={target}", f"data.synthetic.cache_dir={cache}"], env=env, check=True,
                       capture_output=True)
    return _median(run)


def regeneration(spec: SyntheticSpec, cache: Path) -> dict:
    """One damaged image in an entry of its own cache: load_or_generate finds it (full depth) and generates again."""
    entry = cache / spec.digest()
    rel = sorted(p.relative_to(entry).as_posix() for p in entry.rglob("*.png"))[0]
    before = (entry / rel).read_bytes()
    _damage(entry, rel, "flip")
    t = time.perf_counter()
    load_or_generate(spec, cache, verify="full", progress=False)
    return {"file": rel, "regenerated_s": round(time.perf_counter() - t, 1),
            "identical_after": (entry / rel).read_bytes() == before}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/figures/data/cache_integrity.json"))
    ap.add_argument("--faults", type=int, default=12)
    ap.add_argument("--regenerate", action="store_true", help="also time one regeneration of a damaged entry")
    args = ap.parse_args(argv)
    spec = SyntheticSpec()
    load_or_generate(spec, progress=False)
    entry = default_cache_dir() / spec.digest()
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        result = {"entry": spec.digest(), "costs": costs(entry, scratch), "faults": faults(entry, scratch, args.faults)}
        c = result["costs"]
        c["dataset_stage_s"] = round(dataset_stage(default_cache_dir(), scratch), 2)
        for depth in ("sample", "full"):
            c[f"verify_{depth}_share_of_stage"] = round(c[f"verify_{depth}_s"] / c["dataset_stage_s"], 3)
        if args.regenerate:
            shutil.copytree(entry, scratch / "cache" / spec.digest())
            result["regeneration"] = regeneration(spec, scratch / "cache")
    atomic_write_json(args.out, result)
    c, f = result["costs"], result["faults"]
    print(f"entry {spec.digest()}: {c['files']} files, {c['megabytes']} MB")
    print("| check | seconds | share of the run's copy | share of the dataset stage |\n|---|---|---|---|")
    for depth in ("sample", "full"):
        print(f"| {depth} | {c[f'verify_{depth}_s']} | {c[f'verify_{depth}_share_of_copy']:.1%} | "
              f"{c[f'verify_{depth}_share_of_stage']:.1%} |")
    print(f"| the run's copy | {c['copy_s']} | | |\n| the dataset stage (task=generate) | {c['dataset_stage_s']} | | |")
    print(f"\nfaults: {f['damaged']} damaged entries ({f['images_flipped_in_place']} images flipped in place, each "
          f"found by the sample with chance {f['sample_detection_chance_per_flipped_image']}); detected by sample "
          f"{f['detected_sample']}, by full {f['detected_full']}")
    if "regeneration" in result:
        print(f"regenerated in {result['regeneration']['regenerated_s']} s, identical: "
              f"{result['regeneration']['identical_after']}")


if __name__ == "__main__":
    main()
