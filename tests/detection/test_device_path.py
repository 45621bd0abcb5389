"""The visual half on the bank's device: bank matching, TPS-RPM seeds and the proposer.

Two checks. (1) On any machine: every tensor the matching makes follows the bank's device, never torch's
default device. With the default device set to ``meta`` (tensors without storage), a tensor made
without an explicit device lands there, and the first operation that mixes it with the bank's tensors
raises (or, for an index, reads nothing); so a CPU bank matching to the same numbers under that default
shows that nothing in the path is made elsewhere than on the bank's device, which is what a CUDA bank
needs to be matched entirely on CUDA. The check fails on a path that builds its image tensors,
hypotheses or scenes with a bare ``torch.as_tensor``/``torch.arange``. (2) Where CUDA is present: the
device's matches are the CPU's, within the precision the matching has on the problem (the spread of
its results under a few-ulp perturbation of the models, as ``tests/matching/test_tps_rpm.py`` measures
it for TPS-RPM); skipped without CUDA.
"""

import contextlib
import dataclasses

import numpy as np
import pytest
import torch
from drawn_shapes import drawn_bank, drawn_model, scene
from test_windows_and_stereo import window_bank  # noqa: F401  (the module-scoped fixture)

from graspnet_affordance.data.format import Camera
from graspnet_affordance.detection import ProposerConfig, match_bank, match_bank_stereo
from graspnet_affordance.proposer import GraspProposer
from graspnet_affordance.vision.pas import extract_pas

DEVICES = [pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))]
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
# A rectified rig: the right camera 0.1 units to the right, so the planted 30-pixel disparity is at depth 1.
CAMERA = Camera((320, 240), K @ np.hstack([np.eye(3), np.zeros((3, 1))]),
                K @ np.hstack([np.eye(3), [[-0.1], [0.0], [0.0]]]))


@contextlib.contextmanager
def default_device(device):
    before = torch.get_default_device()
    torch.set_default_device(device)
    try:
        yield
    finally:
        torch.set_default_device(before)


@pytest.fixture(scope="module")
def images():
    left, right = scene((170.0, 120.0), 11)[0], scene((140.0, 120.0), 12)[0]
    return left, right, extract_pas(left), extract_pas(right)


def _bank(kind, window_bank, n=2):  # noqa: F811
    if kind == "window":
        bank = window_bank
    else:
        _, book, model = drawn_model()
        bank = drawn_bank([model] * n, book)
    return dataclasses.replace(bank, threshold=torch.full((len(bank),), -1e9, dtype=torch.float64))


def _assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        if isinstance(x, tuple):
            _assert_same(x, y)
        else:
            assert x.device == y.device
            torch.testing.assert_close(x, y, rtol=0, atol=0, equal_nan=True)


@pytest.mark.parametrize("kind", ["hough", "window"])
def test_bank_matching_makes_every_tensor_on_the_banks_device(kind, window_bank, images):  # noqa: F811
    bank = _bank(kind, window_bank)
    _, _, cl, cr = images
    seeds = lambda m: (m.seed_centre[:, None].clone(), m.seed_scale[:, None].clone())  # noqa: E731
    ref = match_bank(bank, cl), match_bank_stereo(bank, cl, cr, disparity=(20.0, 40.0))
    ref_seeded = match_bank(bank, cr, seeds=seeds(ref[0]))
    with default_device("meta"):
        got = match_bank(bank, cl), match_bank_stereo(bank, cl, cr, disparity=(20.0, 40.0))
        got_seeded = match_bank(bank, cr, seeds=seeds(got[0]))
    assert torch.isfinite(ref[0].score).all() and torch.isfinite(ref[1].score).all()
    _assert_same(got, ref)
    _assert_same(got_seeded, ref_seeded)


@pytest.mark.parametrize("stereo", ["independent", "joint"])
@pytest.mark.parametrize("kind", ["hough", "window"])
def test_the_proposer_makes_every_tensor_on_its_device(kind, stereo, window_bank, images):  # noqa: F811
    left, right = (np.repeat(x[..., None], 3, 2) for x in images[:2])
    proposer = GraspProposer(_bank(kind, window_bank), CAMERA, ProposerConfig(stereo=stereo, depth_near=0.5,
                                                                              depth_far=2.0), only_kept=False)
    ref = proposer.propose(left, right, current_q=[1.0, 0.0, 0.0, 0.0])
    with default_device("meta"):
        got = proposer.propose(left, right, current_q=[1.0, 0.0, 0.0, 0.0])
    assert ref and ref[0].location is not None  # a located pair, so triangulation ran too
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert (g.model, g.score, g.left_score, g.right_score) == (r.model, r.score, r.left_score, r.right_score)
        for name in ("box_left", "box_right", "location", "orientation"):
            np.testing.assert_array_equal(getattr(g, name), getattr(r, name))


def test_the_proposer_moves_the_bank_and_answers_on_the_cpu():
    _, book, model = drawn_model()
    bank = drawn_bank([model], book)
    meta = GraspProposer(bank, device="meta")  # a device without storage: where the bank went is all it shows
    assert meta.device == torch.device("meta") and meta.bank.points.device.type == "meta"
    assert meta.mean_q.device.type == "cpu" and meta.hand_q.device.type == "cpu"
    assert GraspProposer(bank).device == torch.device("cpu")


# --- on an accelerator ------------------------------------------------------------------------------------

def _spread(run, bank, draws=3, ulps=4, seed=5):
    """``run(bank)`` and the largest change of its (score, box) when the bank's model points are scaled by
    1 + ulps eps u (u uniform in [-1, 1]): the precision the matching has on this problem. Another device
    rounds differently at the ulp level in every TPS-RPM iteration, which the annealing amplifies as it
    amplifies the perturbation (one order; see tests/matching/test_tps_rpm.py)."""
    base = run(bank)
    gen = torch.Generator().manual_seed(seed)
    spread = [0.0, 0.0]
    for _ in range(draws):
        u = torch.rand(bank.points.shape, generator=gen, dtype=torch.float64) * 2 - 1
        pert = run(dataclasses.replace(bank, points=bank.points * (1 + ulps * torch.finfo(bank.points.dtype).eps * u)))
        for k, (x, y) in enumerate(zip(pert, base, strict=True)):
            ok = torch.isfinite(y)
            spread[k] = max(spread[k], float((x[ok] - y[ok]).abs().max()) if bool(ok.any()) else 0.0)
    return base, spread


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", ["hough", "window"])
def test_bank_matching_on_the_device_gives_the_cpu_matches(kind, device, window_bank, images):  # noqa: F811
    """float64 matching: the device's best score and region box per model within 30 x the CPU's spread plus
    64 eps of the values (a wrong seed, scene or correspondence moves a box by pixels)."""
    bank = _bank(kind, window_bank).to(dtype=torch.float64)
    _, _, cl, cr = images
    det = dataclasses.replace(bank.detection, dtype="float64")

    def run(b):
        m = match_bank_stereo(b, cl, cr, det, disparity=(20.0, 40.0))
        return m.score, m.left.box

    (score, box), spread = _spread(run, bank)
    d_score, d_box = run(bank.to(device))
    assert d_score.device.type == device
    eps = torch.finfo(torch.float64).eps
    for got, ref, s in ((d_score, score, spread[0]), (d_box, box, spread[1])):
        torch.testing.assert_close(got.cpu(), ref, rtol=0, atol=30 * s + 64 * eps * float(ref[torch.isfinite(ref)]
                                                                                           .abs().max()))


@pytest.mark.parametrize("device", DEVICES)
def test_the_proposer_on_the_device_proposes_the_cpus_hypotheses(device, images):
    """float64 matching: a hypothesis per model, scores and boxes within the bound above."""
    left, right = (np.repeat(x[..., None], 3, 2) for x in images[:2])
    _, book, model = drawn_model()
    bank = dataclasses.replace(drawn_bank([model] * 2, book, dtype="float64"),
                               threshold=torch.full((2,), -1e9, dtype=torch.float64))
    config = ProposerConfig(depth_near=0.5, depth_far=2.0)

    def run(b, device=None):
        hyps = GraspProposer(b, CAMERA, config, only_kept=False, device=device).propose(left, right)
        hyps = sorted(hyps, key=lambda h: h.model)  # the two models are copies: their order is a tie
        run.models = [h.model for h in hyps]
        return (torch.tensor([h.score for h in hyps], dtype=torch.float64),
                torch.tensor(np.stack([h.box_left for h in hyps]), dtype=torch.float64))

    (score, box), spread = _spread(run, bank)
    models = run.models
    d_score, d_box = run(bank, device)
    assert run.models == models and len(models) == 2
    eps = torch.finfo(torch.float64).eps
    for got, ref, s in ((d_score, score, spread[0]), (d_box, box, spread[1])):
        torch.testing.assert_close(got, ref, rtol=0, atol=30 * s + 64 * eps * float(ref.abs().max()))
