"""Drawn shapes for the detection tests: a planted cup outline among clutter strokes, and a model of it."""

import cv2
import numpy as np
import torch

from graspnet_affordance.detection import DetectionConfig, ShapeModelBank
from graspnet_affordance.vision.codebook import learn_codebook
from graspnet_affordance.vision.pas import extract_pas
from graspnet_affordance.vision.shape_model import fragment_from_contours, learn_shape_models

# a fragment framed by its grasp-region box itself (the library's default widens it: LearningConfig.context)
TIGHT = dict(context=0.0, min_window=0.0)

# A cup-like outline in box units (box = [-0.5, 0.5] x [-0.35, 0.35] scaled below), as a closed polyline.
SHAPE = np.array([[-0.3, -0.2], [-0.22, 0.22], [0.22, 0.22], [0.3, -0.2], [0.1, -0.2], [0.1, -0.05],
                  [-0.1, -0.05], [-0.1, -0.2]])


def polyline_distance(p, poly):
    a, b = poly, np.roll(poly, -1, 0)
    ab = b - a
    t = np.clip(((p[:, None] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0, 1)
    return np.linalg.norm(p[:, None] - (a + t[..., None] * ab), axis=-1).min(1)


def fragments(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = np.full((160, 200), 40, np.uint8)
        diag = rng.uniform(110, 130)
        centre = np.array([100, 80]) + rng.normal(0, 3, 2)
        jitter = SHAPE + rng.normal(0, 0.008, SHAPE.shape)
        pts = (centre + jitter * diag).round().astype(np.int32)
        cv2.polylines(img, [pts], True, 220, 2)
        for _ in range(3):  # clutter strokes at random places
            a = rng.uniform([0, 0], [200, 160])
            b = a + rng.normal(0, 25, 2)
            cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), int(rng.integers(120, 255)), 2)
        size = np.array([0.8, 0.6]) * diag / np.hypot(0.8, 0.6)
        box = np.concatenate([centre - size / 2, centre + size / 2])
        out.append((img, box))
    return out


def drawn_model():
    """A model learned from 12 drawn fragments of SHAPE with clutter: (fragments, codebook, model)."""
    frags = [fragment_from_contours(extract_pas(img), box, **TIGHT) for img, box in fragments(12, 0)]
    book = learn_codebook(torch.cat([f.pas_descriptor for f in frags]), torch.cat([f.pas_strength for f in frags]),
                          threshold=1.0, max_types=30)
    (model,) = learn_shape_models([frags], book)
    return frags, book, model


def drawn_bank(models, book, **detection):
    """Models of one drawn category as a bank (hand orientations: the identity), matched with ``detection``."""
    n = len(models)
    return ShapeModelBank.from_models(list(models), ["drawn/cup"] * n, list(range(n)), [[0]] * n,
                                      [torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)] * n, [False] * n,
                                      {"drawn": book}, detection=DetectionConfig(**detection))


def scene(centre, seed, diag=120.0, size=(320, 240), shape=True):
    """A grey image with the cup outline at ``centre`` (optional) and clutter strokes; its box (4,)."""
    rng = np.random.default_rng(seed)
    img = np.full((size[1], size[0]), 40, np.uint8)
    if shape:
        cv2.polylines(img, [(np.asarray(centre) + SHAPE * diag).round().astype(np.int32)], True, 220, 2)
    for _ in range(4):
        a = rng.uniform([0, 0], size)
        b = a + rng.normal(0, 25, 2)
        cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), int(rng.integers(120, 255)), 2)
    if not shape:  # something else with corners: a triangle
        c = rng.uniform([60, 60], np.asarray(size) - 60)
        tri = (c + rng.normal(0, 30, (3, 2))).round().astype(np.int32)
        cv2.polylines(img, [tri], True, 220, 2)
    half = np.array([0.8, 0.6]) * diag / np.hypot(0.8, 0.6) / 2
    return img, np.concatenate([np.asarray(centre) - half, np.asarray(centre) + half])
