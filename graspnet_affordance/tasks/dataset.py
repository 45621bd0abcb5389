"""Tasks ``generate`` (write the synthetic data set) and ``describe`` (validate and summarise)."""

from __future__ import annotations

import shutil
import time
from collections import Counter

from graspnet_affordance.data.format import GraspDataset, read_dataset
from graspnet_affordance.data.images import decode_all
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_write_json, atomic_write_text
from graspnet_affordance.synthetic.cache import copy_entry
from graspnet_affordance.synthetic.generator import default_cache_dir, load_or_generate
from graspnet_affordance.tasks.base import RunContext, log


def summarise(data: GraspDataset) -> dict:
    """Objects, samples per object, categories and grasp labels when present, image columns."""
    per_object = Counter(data.object_id.tolist())
    summary = {
        "name": data.name,
        "root": str(data.root) if data.root is not None else None,
        "samples": len(data),
        "objects": len(per_object),
        "samples_per_object": {o: per_object[o] for o in data.objects},
        "has_object_poses": data.obj_p is not None,
        "image_columns": sorted(data.images),
        "camera": data.camera.to_yaml() if data.camera is not None else None,
        "extra_columns": sorted(data.extra_columns),
    }
    if data.category is not None:
        cats: dict[str, set] = {}
        for o, c in zip(data.object_id, data.category):
            cats.setdefault(str(c), set()).add(str(o))
        summary["categories"] = {c: sorted(v) for c, v in sorted(cats.items())}
    if data.grasp_label is not None:
        by_object: dict[str, Counter] = {}
        for o, g in zip(data.object_id, data.grasp_label):
            by_object.setdefault(str(o), Counter())[str(g)] += 1
        summary["grasp_labels_per_object"] = {o: dict(sorted(c.items())) for o, c in by_object.items()}
    return summary


def format_summary(s: dict) -> str:
    counts = list(s["samples_per_object"].values())
    lines = [
        f"data set {s['name']!r}" + (f" at {s['root']}" if s["root"] else ""),
        f"  {s['samples']} samples, {s['objects']} objects "
        f"({min(counts)} to {max(counts)} samples per object)",
    ]
    if "categories" in s:
        lines.append(f"  {len(s['categories'])} categories:")
        for c, objs in s["categories"].items():
            n_types = len(s.get("grasp_labels_per_object", {}).get(objs[0], {}))
            lines.append(f"    {c}: {len(objs)} objects" + (f", {n_types} grasp labels" if n_types else ""))
    else:
        lines.append("  no ground-truth categories (column 'category' absent)")
    if "grasp_labels_per_object" not in s:
        lines.append("  no ground-truth grasp labels (column 'grasp_label' absent)")
    lines.append(f"  object poses: {'yes' if s['has_object_poses'] else 'no'}; "
                 f"images: {', '.join(s['image_columns']) if s['image_columns'] else 'none'}; "
                 f"camera: {'yes' if s['camera'] else 'no'}")
    return "\n".join(lines)


def run_describe(ctx: RunContext) -> dict:
    """Load and validate the data set, decoding every image once (a damaged file is one error line naming its row
    and column), and write its summary."""
    data = ctx.dataset()
    s = summarise(data)
    if data.images:
        s["images_decoded"] = decode_all(data)
    out = ctx.run_dir / "describe"
    atomic_write_json(out / "summary.json", s)
    text = format_summary(s)
    atomic_write_text(out / "summary.txt", text + "\n")
    log.info("%s", text)
    ctx.writer.add_text("data/summary", "    " + text.replace("\n", "\n    "))
    return s


def run_generate(ctx: RunContext) -> dict:
    """Generate (or take from the cache) the synthetic data set and copy it into the run directory: the run's own
    copy (``data.synthetic.hardlink=true``: hard links to the cache's read-only files instead)."""
    started = time.time()
    if ctx.cfg.data.source != "synthetic":
        raise UserError("task=generate needs data=synthetic")
    spec = ctx.synthetic_spec()
    cached = load_or_generate(spec, ctx.cfg.data.synthetic.cache_dir, progress=bool(ctx.cfg.progress))
    target = ctx.run_dir / "dataset"
    if not ctx.is_done_in(target, "dataset"):  # a finished copy of another spec stops here
        tmp = ctx.run_dir / ".dataset.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        copy_entry(cached.root, tmp, hardlink=bool(ctx.cfg.data.synthetic.hardlink))
        shutil.rmtree(target, ignore_errors=True)
        tmp.rename(target)
    data = read_dataset(target)
    ctx._dataset = data
    s = summarise(data)
    cache = ctx.cfg.data.synthetic.cache_dir or default_cache_dir()
    log.info("synthetic data set %s (cache %s) written to %s", spec.digest(), cache, target)
    log.info("%s", format_summary(s))
    ctx.mark_done("dataset", {"digest": spec.digest(), "samples": len(data)}, started)
    return s
