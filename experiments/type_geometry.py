"""How well the grasp-type geometry estimated from the poses agrees with a synthetic data set's ground truth.

    python experiments/type_geometry.py DATASET [--out FILE.json]

DATASET: a synthetic data set directory (its ``dataset.yaml`` holds the generator's block, read here only to
score). Prints, for :func:`graspnet_affordance.vision.type_geometry.estimate_type_geometry`:

* girdle / Watson per grasp type against the generator's ``symmetric`` flag;
* the symmetry axis against the generator's (angle, degrees);
* placements: per object, whether the partition of its samples into placements equals the generator's
  (upright / upside down / rotated), as an adjusted Rand index of 1;
* aspect clusters: the clustering the visual stages now run (object-frame aspects, estimated symmetry)
  against the same mean shift in the generator's canonical frames with its flags and axes (adjusted
  Rand index per grasp type, over the imaged samples).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from sklearn.metrics import adjusted_rand_score

from graspnet_affordance import geometry as G
from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.detection import AspectConfig
from graspnet_affordance.detection.images import _aspect_frames
from graspnet_affordance.vision.aspects import camera_in_object, cluster_aspects
from graspnet_affordance.vision.type_geometry import estimate_type_geometry


def _canonical_clusters(d, labels, info, meta, rows, bw):
    """The mean shift in the generator's canonical frames (z = symmetry axis), with its flags and axes."""
    fp = torch.tensor([meta[o]["sensor_in_canonical"]["p"] for o in d.object_id[rows]], dtype=torch.float64)
    fq = torch.tensor([meta[o]["sensor_in_canonical"]["q"] for o in d.object_id[rows]], dtype=torch.float64)
    direction, x_dir = camera_in_object(torch.as_tensor(d.obj_p[rows]), torch.as_tensor(d.obj_q[rows]), fp, fq,
                                        centre=fp)
    sym = torch.tensor([info[r]["symmetric"] for r in rows])
    axis = torch.tensor([info[r].get("axis", [0.0, 0.0, 1.0]) for r in rows], dtype=torch.float64)
    _, gidx = np.unique(labels[rows], return_inverse=True)
    return cluster_aspects(direction, x_dir, torch.as_tensor(gidx), sym, axis, bw.bandwidth_unidirectional,
                           bw.bandwidth_symmetric).numpy()


def _estimated_clusters(d, labels, geo, rows, bw):
    frame_q = torch.as_tensor(_aspect_frames(d.hand_q, d.object_id, labels, geo.girdle)[rows])
    direction, x_dir = camera_in_object(torch.as_tensor(d.obj_p[rows]), torch.as_tensor(d.obj_q[rows]),
                                        torch.zeros(len(rows), 3, dtype=torch.float64), frame_q)
    _, gidx = np.unique(labels[rows], return_inverse=True)
    return cluster_aspects(direction, x_dir, torch.as_tensor(gidx), torch.as_tensor(geo.girdle[rows]),
                           torch.as_tensor(geo.axis[rows]), bw.bandwidth_unidirectional,
                           bw.bandwidth_symmetric).numpy()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    d = read_dataset(args.dataset, check_images=False)
    meta = (d.meta.get("synthetic") or {}).get("objects")
    if not meta:
        raise SystemExit(f"{args.dataset}: no generator block to score against")
    labels = np.char.add(np.char.add(d.category.astype(str), "/"), d.grasp_label.astype(str))
    info = [meta[o]["grasp_types"][lab] for o, lab in zip(d.object_id, d.grasp_label, strict=True)]
    geo = estimate_type_geometry(d.obj_q, d.hand_q, d.object_id, labels)
    types = np.unique(labels)
    truth_sym = np.array([info[int(np.flatnonzero(labels == t)[0])]["symmetric"] for t in types])
    est_sym = np.array([geo.girdle[labels == t][0] for t in types])
    errs = []
    for i in np.flatnonzero(geo.girdle & np.array([x["symmetric"] for x in info])):
        frame = torch.tensor(meta[d.object_id[i]]["sensor_in_canonical"]["q"], dtype=torch.float64)
        a = G.quat_rotate(G.quat_conjugate(frame), torch.tensor(info[i]["axis"], dtype=torch.float64)).numpy()
        errs.append(np.degrees(np.arccos(min(1.0, abs(float(a @ geo.axis[i])) / np.linalg.norm(a)))))
    place = np.array([x["placement"] for x in info])
    objects = np.unique(d.object_id)
    same_place = [adjusted_rand_score(place[d.object_id == o], geo.placement[d.object_id == o]) > 1 - 1e-12
                  for o in objects]
    rows = np.flatnonzero(d.images.get("img_obj_left", np.full(len(d), "")) != "") if d.images else np.arange(0)
    rows = rows if len(rows) else np.arange(len(d))
    bw = AspectConfig()
    ref, est = _canonical_clusters(d, labels, info, meta, rows, bw), _estimated_clusters(d, labels, geo, rows, bw)
    ari = {t: adjusted_rand_score(ref[labels[rows] == t], est[labels[rows] == t]) for t in types}
    res = {"types": len(types), "girdle_flag_agrees": int((truth_sym == est_sym).sum()),
           "girdle_flag_disagrees": types[truth_sym != est_sym].tolist(),
           "axis_error_deg": {"median": float(np.median(errs)), "max": float(np.max(errs)), "samples": len(errs)},
           "objects": len(objects), "placement_partition_agrees": int(np.sum(same_place)),
           "aspect_ari": {"samples": len(rows), "mean": float(np.mean(list(ari.values()))),
                          "min": float(min(ari.values())), "types_at_1": int(sum(v > 1 - 1e-12 for v in ari.values())),
                          "lowest": dict(sorted(ari.items(), key=lambda kv: kv[1])[:5])}}
    print(json.dumps(res, indent=2))
    if args.out:
        args.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
