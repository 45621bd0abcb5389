"""Matching a shape-model bank in one image (seed §7.3): every model at once, in four named steps.

1. :func:`seed_hypotheses`: placements (centre, scale) per model, from Hough voting of the image's PAS
   (or given, e.g. along the epipolar line of a match in the other image);
2. :func:`seed_scenes`: each seed's scene, the image's edgel points inside the seed's box;
3. :func:`anneal_seeds`: TPS-RPM for all (model, seed) problems in one batch; coarse-to-fine, all seeds
   over the first temperatures, then only each model's best to the end;
4. :func:`region_boxes`: each model's best match and its grasp-region box.

:func:`match_bank` runs the four; :func:`image_pas` turns an image into the PAS they read, with the
foreground isolated the way the bank was learned.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.detection.bank import ShapeModelBank
from graspnet_affordance.detection.config import DetectionConfig, PASConfig
from graspnet_affordance.detection.windows import window_seeds
from graspnet_affordance.matching.hough import HoughGrid, HoughHypotheses, ImagePAS, ModelPAS, hough_hypotheses
from graspnet_affordance.matching.stereo import EPIPOLAR_WEIGHT, epipolar_error, stereo_pair_cost
from graspnet_affordance.matching.tps import scaled_system, tps_system
from graspnet_affordance.matching.tps_rpm import AnnealState, TPSRPMConfig, tps_rpm
from graspnet_affordance.vision.codebook import PASCodebook, soft_assign
from graspnet_affordance.vision.contact import ColourModel, suppress_background
from graspnet_affordance.vision.pas import ImageContours, PASImage, extract_pas
from graspnet_affordance.vision.shape_model import deformation_at_scale, sample_segments

__all__ = ["BankMatch", "StereoBankMatch", "SeedScenes", "image_pas", "seed_hypotheses", "bank_hypotheses",
           "seed_scenes", "anneal_seeds",
           "region_boxes", "match_bank", "stereo_pairs", "match_bank_stereo"]


class BankMatch(NamedTuple):
    """Best match per model: score (M,) (-inf without a hypothesis), region box (M, 4), warped model points
    (M, K, 2), and the seed it came from: centre (M, 2) and scale (M,) pixels (a model without any Hough
    peak keeps its first seed's placement, unmatched, with score -inf). ``seed_boxes`` (M, H, 4):
    the model's region box at every seed's placement before matching, NaN for invalid seeds (what the
    hypotheses alone would propose; for diagnosing the seeding step); ``seed_box`` (M, 4) that box at the
    seed TPS-RPM kept (the one the match came from; NaN without a valid seed); ``affine`` (M, 3, 2) the affine
    part of the match's TPS in image coordinates, ``x -> affine[0] + x affine[1:]`` for row vectors x (the
    identity without a match). All float64."""

    score: Tensor
    box: Tensor
    warped: Tensor
    seed_centre: Tensor
    seed_scale: Tensor
    seed_boxes: Tensor
    seed_box: Tensor
    affine: Tensor


class SeedScenes(NamedTuple):
    """The scene of every (model, seed) problem: the image's edgel points (N, 2) with their orientations
    (N,), and per problem the columns it uses, ``index`` (M·H, n) into them, with ``mask`` (M·H, n)."""

    points: Tensor
    orientation: Tensor
    index: Tensor
    mask: Tensor


class _Annealed(NamedTuple):
    """What is kept of a TPS-RPM run: score (B,), affine (B, 3, 2), warped (B, K, 2), state."""

    score: Tensor
    affine: Tensor
    warped: Tensor
    state: AnnealState


def image_pas(image: np.ndarray, background: np.ndarray | None = None, config: PASConfig | None = None,
              shadow: ColourModel | None = None) -> ImageContours:
    """The PAS of an RGB (H, W, 3) uint8 image; with its ``background`` image (the same view without the
    object) everything else is greyed out first (``config.suppress_background``), and with a ``shadow``
    colour model the cast shadow too (``config.suppress_shadow``)."""
    config = config or PASConfig()
    if background is not None and config.suppress_background:
        image = suppress_background(image, background, shadow=shadow if config.suppress_shadow else None)
    return extract_pas(image, **config.extract_kwargs())


def _as(x: Tensor, dtype: torch.dtype) -> Tensor:
    return x.to(dtype) if x.is_floating_point() else x


def seed_hypotheses(bank: ShapeModelBank, contours: ImageContours | PASImage, codebook: PASCodebook,
                    config: DetectionConfig, seeds: tuple[Tensor, Tensor] | None = None) -> HoughHypotheses:
    """Step 1: ``config.initial_matches`` placements per model from Hough voting (centre (M, H, 2), scale (M, H)
    pixels, valid (M, H): False where a model has fewer peaks) or, with ``config.hypotheses="window"``, from
    the bank's sliding-window classifiers (:func:`~graspnet_affordance.detection.windows.window_seeds`), or
    the given ``seeds`` (centre (M, H, 2), scale (M, H)), all valid.

    The scales searched are ``config.scale_range`` x the models' training window diagonals (the camera sees
    the table from a known distance); without a range 8 to 400 pixels."""
    dt, dev = config.torch_dtype, bank.device
    if seeds is not None:
        sc, ss = (torch.as_tensor(x, dtype=dt, device=dev) for x in seeds)
        return HoughHypotheses(sc, ss, torch.zeros_like(ss), torch.ones_like(ss), torch.ones_like(ss, dtype=torch.bool))
    if config.hypotheses == "window":
        return window_seeds(bank, contours, codebook, config)
    h, w = contours.shape
    bounds = None
    if config.scale_range is None:
        grid = HoughGrid(w, h, bin_xy=8.0, scale_min=8.0, scale_max=400.0)
    else:  # each model its own scales, on bins that do not depend on the other models in the bank
        lo, hi = config.scale_range
        diag = _as(bank.box_diagonal, dt)
        bounds = torch.stack([lo * diag, hi * diag], dim=-1)
        grid = HoughGrid.covering(w, h, float(bounds[:, 0].min()), float(bounds[:, 1].max()), bin_xy=4.0,
                                  bin_log_scale=0.1)
    pas = contours.pas
    model = ModelPAS(_as(bank.part_pos, dt), _as(bank.part_scale, dt), bank.part_type, _as(bank.part_weight, dt),
                     bank.part_mask)
    on = dict(dtype=dt, device=dev)
    image = ImagePAS(torch.as_tensor(pas.location, **on), torch.as_tensor(pas.scale, **on),
                     soft_assign(codebook, pas.descriptor).to(**on), torch.as_tensor(pas.strength, **on))
    return hough_hypotheses(model, image, grid, top_k=config.initial_matches, scale_bounds=bounds)


def seed_scenes(contours: ImageContours | PASImage, hyp: HoughHypotheses, config: DetectionConfig) -> SeedScenes:
    """Step 2: per (model, seed) problem the image's edgel points inside the seed's box, at most
    ``config.max_scene_points`` of them; an invalid seed, or a box with no point, keeps one (outlier) point.
    The scenes are on the device of the hypotheses."""
    dt, dev = config.torch_dtype, hyp.centre.device
    seg_pts, seg_ori = sample_segments(contours.segments.back, contours.segments.front, 4)
    scene = torch.as_tensor(seg_pts.reshape(-1, 2), dtype=dt, device=dev)
    sori = torch.as_tensor(np.repeat(seg_ori, 4), dtype=dt, device=dev)
    centre, scale = hyp.centre.reshape(-1, 2), hyp.scale.reshape(-1)
    lo = centre - 0.5 * scale[:, None]
    inside = ((scene[None] >= lo[:, None]) & (scene[None] <= (lo + scale[:, None])[:, None])).all(-1)
    # One random order of the image's points, shared by every seed: a seed's scene does not depend on the
    # other models or seeds in the batch (drawn on the CPU: the same order on every device).
    order = torch.rand(len(scene), generator=torch.Generator().manual_seed(0), dtype=dt, device="cpu")
    rank = order.to(dev) + inside.to(dt)
    sel = rank.topk(min(config.max_scene_points, len(scene)), dim=1).indices
    smask = inside.gather(1, sel) & hyp.valid.reshape(-1, 1)
    smask[:, 0] |= ~smask.any(1)
    return SeedScenes(scene, sori, sel, smask)


class _ProblemSet(NamedTuple):
    """The (model, seed) problems of one image, row ``m H + h``: model (B,), placed centre (B, 2), scale (B,),
    valid (B,), the deformation subspace at that scale (B, P), (B, P, D), and the scene columns (B, n)."""

    model_of: Tensor
    placed_centre: Tensor
    scale: Tensor
    valid: Tensor
    deformation: tuple[Tensor, Tensor]
    scenes: SeedScenes


def _problem_set(bank: ShapeModelBank, hyp: HoughHypotheses, scenes: SeedScenes, dt: torch.dtype) -> _ProblemSet:
    M, H = hyp.scale.shape
    pts, pmask = _as(bank.points, dt), bank.point_mask
    centre, scale = hyp.centre.reshape(-1, 2).to(dt), hyp.scale.reshape(-1).to(dt)
    model_of = torch.arange(M, device=centre.device).repeat_interleave(H)
    placed_centre = centre + scale[:, None] * (pts[model_of] * pmask[model_of, :, None]).sum(1) / pmask[
        model_of].sum(1, keepdim=True)
    dm, db = deformation_at_scale(_as(bank.deformation_mean, dt)[model_of], _as(bank.deformation_basis, dt)[model_of],
                                  scale)
    return _ProblemSet(model_of, placed_centre, scale, hyp.valid.reshape(-1), (dm, db), scenes)


def _anneal_rows(bank: ShapeModelBank, sets: list[_ProblemSet], rows: Tensor, config: DetectionConfig,
                 steps: slice | None = None, state: AnnealState | None = None) -> _Annealed:
    """TPS-RPM on problems ``rows`` of every set, set after set in one batch (two sets: a stereo pair's left
    and right problems, annealed together by Algorithm 8). A row valid in every set is annealed; the others
    keep the seed's placement with score -inf."""
    dt, dev = config.torch_dtype, bank.device
    pts, ori, pmask = _as(bank.points, dt), _as(bank.orientation, dt), bank.point_mask
    K = pts.shape[1]
    w = pmask.unsqueeze(-1).to(dt)
    centred = (pts - (pts * w).sum(1, keepdim=True) / w.sum(1, keepdim=True)) * w  # (M, K, 2)
    systems = tps_system(centred, pmask)  # one eigendecomposition per model, scaled per placement
    n_sets, B = len(sets), len(rows)
    m_rows = sets[0].model_of[rows]
    v0 = torch.cat([p.scale[rows, None, None] * centred[m_rows] for p in sets])
    ident = torch.eye(3, dtype=dt, device=dev)[:, 1:].expand(n_sets * B, 3, 2)
    width = sets[0].scenes.index.shape[1]
    out = _Annealed(torch.full((n_sets * B,), -np.inf, dtype=dt, device=dev), ident.clone(),
                    torch.cat([(p.placed_centre[rows, None] + v) * w[m_rows]
                               for p, v in zip(sets, v0.split(B), strict=True)]),
                    AnnealState(torch.zeros(n_sets * B, K, dtype=dt, device=dev),
                                torch.zeros(n_sets * B, width, dtype=dt, device=dev), v0,
                                ident.clone(), torch.zeros_like(v0)))
    valid = torch.stack([p.valid[rows] for p in sets]).all(0)
    live = torch.nonzero(valid).squeeze(1)
    if not len(live):
        return out
    r = rows[live]
    # Only the columns of ``index`` that some problem uses (inside points rank first, so a prefix about as wide
    # as the largest scene among them): padded columns cost as much as real ones.
    n = max(int(p.scenes.mask[r].any(0).nonzero().max()) + 1 for p in sets)
    batch = torch.cat([live + k * B for k in range(n_sets)])
    st = None if state is None else state.select(batch)._replace(g=state.g[batch, :n])
    m = sets[0].model_of[r]
    cat = lambda f: torch.cat([f(p) for p in sets])  # noqa: E731
    mm = m.repeat(n_sets)
    res = tps_rpm(pts[mm], cat(lambda p: p.scenes.points[p.scenes.index[r, :n]]), pmask[mm],
                  cat(lambda p: p.scenes.mask[r, :n]), (cat(lambda p: p.placed_centre[r]), cat(lambda p: p.scale[r])),
                  model_orientation=ori[mm],
                  scene_orientation=cat(lambda p: p.scenes.orientation[p.scenes.index[r, :n]]),
                  deformation=(cat(lambda p: p.deformation[0][r]), cat(lambda p: p.deformation[1][r])), steps=steps,
                  state=st, system=scaled_system(systems, mm, cat(lambda p: p.scale[r])), stereo=n_sets == 2,
                  **config.annealing())
    out.score[batch] = _score(res, config)
    for x, y in zip((*out[1:3], *out.state), (res.affine, res.warped, *res.state), strict=True):
        x[batch, : y.shape[1]] = y  # g (B, n) fills the first n columns; the rest stay 0 (masked points)
    return out


def _score(res, config: DetectionConfig) -> Tensor:
    """(B,) the matching score of TPS-RPM results: TPS-RPM's own (``w_matched`` x the matched fraction, the seed's
    normalised terms) or, with ``config.matched_term="count"``, ``w_matched`` x the number of matched points (the
    seed's §2.4.2, which weighs the count by Table 8.1's Wnomp)."""
    if config.matched_term == "fraction":
        return res.score
    return res.score + config.w_matched * (res.terms["matched"] - res.terms["matched_fraction"])


def _pair_rank(res: _Annealed, n_sets: int, epipolar_weight: float, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Per problem the score seeds are ranked by: one image its score; a stereo pair left + right - the weighted
    epipolar error of the matched model points (seed §7.3.1). Returns (rank (B,), epipolar (B,))."""
    B = len(res.score) // n_sets
    if n_sets == 1:
        return res.score, torch.zeros_like(res.score)
    epi = epipolar_error(res.warped[:B], res.warped[B:], mask=mask)
    return res.score[:B] + res.score[B:] - epipolar_weight * epi, epi


def anneal_seeds(bank: ShapeModelBank, hyp: HoughHypotheses | list[HoughHypotheses],
                 scenes: SeedScenes | list[SeedScenes], config: DetectionConfig,
                 epipolar_weight: float = EPIPOLAR_WEIGHT) -> tuple[_Annealed, Tensor]:
    """Step 3: TPS-RPM from every valid seed, all (model, seed) problems in one batch.

    Given two images' seeds (lists ``[left, right]``, seed h of model m in both forming a stereo pair),
    each pair is matched by Algorithm 8 (both images annealed together, their TPS pulled toward each other)
    and ranked by the pair's score (:func:`_pair_rank`). With ``config.prune_after`` > 0 every seed is
    annealed over that fraction of the temperatures, then only each model's ``config.keep_seeds`` best
    (by the matching score there) to the end, continuing their state. Problems of invalid seeds are not
    annealed: score -inf, the seed's placement.
    Returns the annealed problems (rows of ``kept``, set after set) and ``kept`` (M, kept seeds), their
    problem indices (model m's seed h is problem ``m H + h``).
    """
    hyps = hyp if isinstance(hyp, list) else [hyp]
    scenes = scenes if isinstance(scenes, list) else [scenes]
    width = max(sc.index.shape[1] for sc in scenes)  # the images of a pair may have fewer points than the cap
    scenes = [sc._replace(index=torch.nn.functional.pad(sc.index, (0, width - sc.index.shape[1])),
                          mask=torch.nn.functional.pad(sc.mask, (0, width - sc.mask.shape[1]))) for sc in scenes]
    dt = config.torch_dtype
    sets = [_problem_set(bank, h, sc, dt) for h, sc in zip(hyps, scenes, strict=True)]
    M, H = hyps[0].scale.shape
    kept = torch.arange(M * H, device=bank.device).view(M, H)
    n_temp = len(TPSRPMConfig(**config.annealing()).temperatures)
    k = round(config.prune_after * n_temp)
    if config.keep_seeds < H and 0 < k < n_temp:
        first = _anneal_rows(bank, sets, kept.reshape(-1), config, slice(0, k))
        rank, _ = _pair_rank(first, len(sets), epipolar_weight, bank.point_mask[sets[0].model_of])
        top = rank.view(M, H).topk(config.keep_seeds, 1).indices  # (M, keep_seeds)
        kept = kept.gather(1, top)
        rows = kept.reshape(-1)
        state = first.state.select(torch.cat([rows + i * M * H for i in range(len(sets))]))
        return _anneal_rows(bank, sets, rows, config, slice(k, None), state), kept
    return _anneal_rows(bank, sets, kept.reshape(-1), config), kept


def region_boxes(bank: ShapeModelBank, hyp: HoughHypotheses, res: _Annealed, kept: Tensor,
                 config: DetectionConfig, rank: Tensor | None = None) -> BankMatch:
    """Step 4: each model's best match and its grasp region.

    The region is the model's region box placed by the seed, then moved and scaled by the affine part of
    the fitted TPS (its centre through the affine map, at most ``config.max_box_shift`` x the seed's scale
    from where the seed put it; its size by sqrt |det A|, within a factor ``config.max_box_scale`` of the
    seed's). The warp is left out: the region's corners can
    lie away from the model's points, where a TPS extrapolates badly; on held-out views the seed's
    placement hit the region more often than the freely fitted box (docs/shape_models.md).
    ``rank`` (rows of ``res``): what picks each model's best problem (default its score; a stereo pair's
    score, so that both images report the same pair).
    """
    dt = config.torch_dtype
    M, H = hyp.scale.shape
    centre, scale = hyp.centre.reshape(-1, 2), hyp.scale.reshape(-1)
    model_of = torch.arange(M, device=kept.device).repeat_interleave(H)
    score = res.score.view(M, kept.shape[1])
    j = (score if rank is None else rank.view(M, kept.shape[1])).argmax(1)
    b = kept.gather(1, j[:, None]).squeeze(1)  # the best problem of each model
    rb = torch.arange(M, device=kept.device) * kept.shape[1] + j  # ... its row in ``res``
    region = bank.region.to(dt)[model_of]  # (M·H, 4)
    seed_mid = centre + scale[:, None] * (region[:, :2] + region[:, 2:]) / 2  # (M·H, 2) pixels
    seed_half = scale[:, None] * (region[:, 2:] - region[:, :2]) / 2
    A = res.affine[rb]  # (M, 3, 2) in image coordinates: x -> A[0] + x A[1:]
    mid = A[:, 0] + (seed_mid[b].unsqueeze(1) @ A[:, 1:]).squeeze(1)
    if math.isfinite(config.max_box_shift):
        move = mid - seed_mid[b]
        limit = config.max_box_shift * scale[b]
        mid = seed_mid[b] + move * (limit / move.norm(dim=1).clamp_min(1e-12)).clamp_max(1.0)[:, None]
    grow = config.max_box_scale
    half = seed_half[b] * torch.linalg.det(A[:, 1:]).abs().sqrt().clamp(1 / grow, grow)[:, None]
    box = torch.cat([mid - half, mid + half], 1)
    seed_boxes = torch.cat([seed_mid - seed_half, seed_mid + seed_half], 1).view(M, H, 4)
    seed_boxes = torch.where(hyp.valid.view(M, H, 1), seed_boxes, torch.full_like(seed_boxes, float("nan")))
    out = (score.gather(1, j[:, None]).squeeze(1), box, res.warped[rb], centre[b], scale[b], seed_boxes,
           seed_boxes.view(M * H, 4)[b], A)
    return BankMatch(*(x.to(torch.float64) for x in out))


def _no_match(bank: ShapeModelBank, dtype: torch.dtype) -> BankMatch:
    M, on = len(bank), dict(dtype=torch.float64, device=bank.device)
    return BankMatch(torch.full((M,), -np.inf, **on), torch.zeros(M, 4, **on), bank.points.to(dtype).to(**on),
                     torch.zeros(M, 2, **on), torch.ones(M, **on), torch.full((M, 0, 4), np.nan, **on),
                     torch.full((M, 4), np.nan, **on), _identity_affine(M, **on))


def _identity_affine(M: int, dtype: torch.dtype, device) -> Tensor:
    """(M, 3, 2) the identity map ``x -> 0 + x I``."""
    return torch.eye(3, dtype=dtype, device=device)[:, 1:].expand(M, 3, 2).clone()


def _checked_codebook(bank: ShapeModelBank, codebook: PASCodebook | None, caller: str) -> PASCodebook | None:
    """The codebook a bank is matched with: the given one, else that of the bank's one category (None: the bank's
    categories each vote with their own, :func:`bank_hypotheses`)."""
    if not len(bank):
        raise ValueError(f"{caller}: the bank has no models")
    if codebook is None and len(bank.categories) == 1:
        codebook = bank.codebook(bank.categories[0])
    return codebook


def bank_hypotheses(bank: ShapeModelBank, contours: ImageContours | PASImage, codebook: PASCodebook | None,
                    config: DetectionConfig, seeds: tuple[Tensor, Tensor] | None = None) -> HoughHypotheses:
    """Step 1 for a bank of one or several categories: :func:`seed_hypotheses` with ``codebook``, or (None) each
    category's models with its own codebook, the hypotheses (M, H) back in the bank's model order. A model's
    hypotheses do not depend on the other models (nor categories) beside it."""
    if seeds is not None or codebook is not None:
        return seed_hypotheses(bank, contours, codebook, config, seeds)
    parts = []
    for c in bank.categories:  # one vote per category codebook; the annealing after it is one batch
        idx = torch.tensor([i for i, x in enumerate(bank.category) if x == c], device=bank.device)
        parts.append((idx, seed_hypotheses(bank.select(idx), contours, bank.codebook(c), config)))
    H = max(h.scale.shape[1] for _, h in parts)
    out = [torch.zeros(len(bank), H, *x.shape[2:], dtype=x.dtype, device=x.device) for x in parts[0][1]]
    for idx, h in parts:
        for o, x in zip(out, h, strict=True):
            o[idx, : x.shape[1]] = x  # fewer hypotheses: the rest stay invalid (valid False)
    return HoughHypotheses(*out)


def match_bank(bank: ShapeModelBank, contours: ImageContours | PASImage, config: DetectionConfig | None = None,
               seeds: tuple[Tensor, Tensor] | None = None, codebook: PASCodebook | None = None) -> BankMatch:
    """Best match of every model of ``bank`` in one image (steps 1-4 above).

    Args:
        bank: the models; those of one category share its PAS codebook, and with several categories each votes
            with its own (its seeds as if matched alone), all annealed in one batch.
        contours: the image's :class:`~graspnet_affordance.vision.pas.ImageContours` or its
            :meth:`~graspnet_affordance.vision.pas.ImageContours.light` form (segments, PAS and image size
            are all that is read), e.g. from :func:`image_pas`.
        config: the detection settings (default: the bank's own, those its thresholds were chosen under).
        seeds: ``(centre (M, H, 2), scale (M, H))`` placements to match from instead of Hough voting.
        codebook: one codebook for every model (default: each category's own).
    Returns:
        :class:`BankMatch`.
    """
    config = config or bank.detection
    codebook = _checked_codebook(bank, codebook, "match_bank")
    if len(contours.segments.back) == 0 or (len(contours.pas) == 0 and seeds is None):
        return _no_match(bank, config.torch_dtype)
    hyp = bank_hypotheses(bank, contours, codebook, config, seeds)
    scenes = seed_scenes(contours, hyp, config)
    res, kept = anneal_seeds(bank, hyp, scenes, config)
    return region_boxes(bank, hyp, res, kept, config)


class StereoBankMatch(NamedTuple):
    """Best stereo pair per model: the pair's match in the ``left`` and the ``right`` image
    (:class:`BankMatch` each), ``epipolar`` (M,) the epipolar error of its matched model points, and
    ``score`` (M,) the pair's score, left + right - ``epipolar_weight`` x epipolar (-inf: no pair)."""

    left: BankMatch
    right: BankMatch
    epipolar: Tensor
    score: Tensor


def stereo_pairs(left: HoughHypotheses, right: HoughHypotheses, k: int, sigma: float,
                 disparity: tuple[float, float] | None = None) -> tuple[HoughHypotheses, HoughHypotheses]:
    """The ``k`` left/right hypothesis pairs of lowest Eq. 7.3 cost per model (seed §7.3.1).

    Args:
        left, right: (M, H) and (M, H') hypotheses of each image.
        sigma: Eq. 7.3's epipolar tolerance (squared pixels).
        disparity: (lowest, highest) horizontal disparity ``x_left - x_right`` in pixels of the workspace
            (a rectified rig); pairs outside are no candidates.
    Returns:
        the pairs' left and right hypotheses, (M, k) each, cheapest first; ``valid`` False where a model has
        fewer than k admissible pairs.
    """
    M, H = left.scale.shape
    H2 = right.scale.shape[1]
    tiny = torch.finfo(left.scale.dtype).tiny
    cost = stereo_pair_cost(left.centre, left.scale.clamp_min(tiny), right.centre, right.scale.clamp_min(tiny),
                            sigma)  # (M, H, H')
    ok = left.valid[:, :, None] & right.valid[:, None, :]
    if disparity is not None:
        d = left.centre[:, :, None, 0] - right.centre[:, None, :, 0]
        ok &= (d >= disparity[0]) & (d <= disparity[1])
    best, flat = cost.masked_fill(~ok, torch.inf).flatten(1).topk(min(int(k), H * H2), dim=1, largest=False)
    valid = torch.isfinite(best)

    def take(h: HoughHypotheses, idx: Tensor) -> HoughHypotheses:
        return HoughHypotheses(h.centre.gather(1, idx[..., None].expand(-1, -1, 2)), h.scale.gather(1, idx),
                               h.rotation.gather(1, idx), h.score.gather(1, idx), valid)

    return take(left, flat // H2), take(right, flat % H2)


def _half(res: _Annealed, i: int, B: int) -> _Annealed:
    rows = torch.arange(i * B, (i + 1) * B, device=res.score.device)
    return _Annealed(res.score[rows], res.affine[rows], res.warped[rows], res.state.select(rows))


def match_bank_stereo(bank: ShapeModelBank, left: ImageContours | PASImage, right: ImageContours | PASImage,
                      config: DetectionConfig | None = None, codebook: PASCodebook | None = None,
                      disparity: tuple[float, float] | None = None, pair_sigma: float = 16.0,
                      epipolar_weight: float = EPIPOLAR_WEIGHT) -> StereoBankMatch:
    """Best stereo match of every model of ``bank`` in a rectified image pair (seed §7.3.1, Algorithm 8).

    Each image's hypotheses (step 1, Hough or sliding windows) are paired by Eq. 7.3
    (:func:`stereo_pairs`, ``config.initial_matches`` pairs per model), every pair is matched by TPS-RPM
    in both images at once with the two TPS pulled toward each other, and the pair of highest
    ``left + right - epipolar_weight x epipolar error`` is each model's match (Table 8.1: Wepi = 0.01).

    Args:
        bank, config, codebook: as :func:`match_bank`.
        left, right: the two images' PAS (:func:`image_pas`).
        disparity: the workspace's (lowest, highest) disparity in pixels, ``x_left - x_right``.
        pair_sigma: Eq. 7.3's tolerance, squared pixels; epipolar_weight: Wepi.
    Returns:
        :class:`StereoBankMatch`.
    """
    config = config or bank.detection
    codebook = _checked_codebook(bank, codebook, "match_bank_stereo")
    M = len(bank)
    if any(len(c.segments.back) == 0 or len(c.pas) == 0 for c in (left, right)):
        none = _no_match(bank, config.torch_dtype)
        return StereoBankMatch(none, none, torch.zeros_like(none.score), none.score.clone())
    hl, hr = (bank_hypotheses(bank, c, codebook, config) for c in (left, right))
    pl, pr = stereo_pairs(hl, hr, config.initial_matches, pair_sigma, disparity)
    res, kept = anneal_seeds(bank, [pl, pr], [seed_scenes(left, pl, config), seed_scenes(right, pr, config)], config,
                             epipolar_weight)
    B, H = kept.numel(), pl.scale.shape[1]
    rank, epi = _pair_rank(res, 2, epipolar_weight, bank.point_mask[kept.reshape(-1) // H])
    lm = region_boxes(bank, pl, _half(res, 0, B), kept, config, rank)
    rm = region_boxes(bank, pr, _half(res, 1, B), kept, config, rank)
    j = rank.view(M, -1).argmax(1, keepdim=True)
    f64 = torch.float64
    return StereoBankMatch(lm, rm, epi.view(M, -1).gather(1, j).squeeze(1).to(f64),
                           rank.view(M, -1).gather(1, j).squeeze(1).to(f64))
