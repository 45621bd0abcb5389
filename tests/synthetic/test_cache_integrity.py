"""A run's data set is its own, the cache is verified on use, and a broken image is one clear line."""

import json
import logging
import os
import stat
import subprocess
import sys

import cv2
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.synthetic.cache import SAMPLED_IMAGES, CacheMismatch, verify_entry
from graspnet_affordance.synthetic.generator import SyntheticSpec, load_or_generate
from graspnet_affordance.tasks import RunContext, run_generate

# Two mugs' worth of triplets: fewer images than the per-use sample, so "sample" checks every file here.
SPEC = dict(categories=["mug"], objects_per_category=1, samples_per_type=10, views_per_type=2)
OVERRIDES = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=1",
             "data.synthetic.samples_per_type=10", "data.synthetic.views_per_type=2", "progress=false"]


def _flip(path, offset: int = 60, n: int = 4) -> bytes:
    """Overwrite ``n`` bytes of ``path`` in place (its size unchanged), as a disk or a careless edit would;
    returns the original content."""
    before = path.read_bytes()
    os.chmod(path, 0o644)
    with open(path, "r+b") as fh:
        fh.seek(offset)
        fh.write(bytes(b ^ 0xFF for b in before[offset:offset + n]))
    return before


def _images(root):
    return sorted(p for p in (root / "images").rglob("*.png") if "background" not in p.name)


def test_a_corrupted_cached_image_is_found_and_the_entry_generated_again(tmp_path, caplog):
    spec = SyntheticSpec(**SPEC)
    load_or_generate(spec, tmp_path, progress=False)
    root = tmp_path / spec.digest()
    manifest = json.loads((root / "manifest.json").read_text())
    images = _images(root)
    assert len(images) <= SAMPLED_IMAGES and len(manifest["files"]) == len(list(root.rglob("*.png"))) + 2
    assert all(not stat.S_IMODE(p.stat().st_mode) & 0o222 for p in images)  # sealed read-only
    victim = images[len(images) // 2]
    original = _flip(victim)
    with pytest.raises(CacheMismatch, match="content differs"):
        verify_entry(root, "full")
    with caplog.at_level(logging.WARNING, logger="graspnet_affordance"):
        data = load_or_generate(spec, tmp_path, progress=False)
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and victim.relative_to(root).as_posix() in warned[0], warned
    assert victim.read_bytes() == original  # generated again, byte for byte (the generator is seeded)
    assert verify_entry(root, "full")["files"] == manifest["files"] and data.root == root
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".{spec.digest()}.") and p.is_dir()]


def test_a_file_of_another_size_or_missing_or_unlisted_is_a_mismatch(tmp_path):
    spec = SyntheticSpec(**SPEC)
    load_or_generate(spec, tmp_path, progress=False)
    root = tmp_path / spec.digest()
    image = _images(root)[0]
    os.chmod(image, 0o644)
    image.write_bytes(image.read_bytes() + b"\0")
    with pytest.raises(CacheMismatch, match="bytes, the manifest says"):
        verify_entry(root, "sample")
    image.unlink()
    with pytest.raises(CacheMismatch, match="missing"):
        verify_entry(root, "sample")
    (root / "images" / "stray.png").write_bytes(b"x")
    with pytest.raises(CacheMismatch):
        verify_entry(root, "sample")
    manifest = json.loads((root / "manifest.json").read_text())
    manifest.pop("files")
    os.chmod(root / "manifest.json", 0o644)
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CacheMismatch, match="lists no files"):  # an entry of an older version
        verify_entry(root, "sample")


def _config(overrides):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def test_a_runs_data_set_is_its_own(tmp_path):
    cache = tmp_path / "cache"
    runs = []
    for name in ("a", "b"):
        ctx = RunContext(_config([*OVERRIDES, f"data.synthetic.cache_dir={cache}"]), tmp_path / name)
        run_generate(ctx)
        ctx.close()
        runs.append(tmp_path / name / "dataset")
    entry = cache / SyntheticSpec(**SPEC).digest()
    rel = _images(entry)[0].relative_to(entry)
    mine, other, cached = runs[0] / rel, runs[1] / rel, entry / rel
    assert mine.stat().st_ino != cached.stat().st_ino and other.stat().st_ino != cached.stat().st_ino
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(mine.stat().st_mode) == 0o666 & ~mask  # a run's files follow the umask ...
    for d in (runs[0], runs[0] / "images"):
        assert stat.S_IMODE(d.stat().st_mode) == 0o777 & ~mask  # ... and so do its directories (not 0700)
    before = cached.read_bytes()
    mine.write_bytes(b"edited in run a")  # a user edits an image of one run
    assert cached.read_bytes() == before and other.read_bytes() == before
    verify_entry(entry, "full")
    if os.geteuid() != 0:  # (root writes through any mode)
        with pytest.raises(PermissionError):
            cached.write_bytes(b"through the cache")
    linked = RunContext(_config([*OVERRIDES, f"data.synthetic.cache_dir={cache}", "data.synthetic.hardlink=true"]),
                        tmp_path / "linked")
    run_generate(linked)
    linked.close()
    assert (tmp_path / "linked" / "dataset" / rel).stat().st_ino == cached.stat().st_ino  # only when asked for


def _broken_png_set(tmp_path):
    """A user's data set (the generator's output written as a directory) with one PNG damaged inside: its size
    and header intact, its pixel data not."""
    spec = SyntheticSpec(**SPEC)
    load_or_generate(spec, tmp_path / "cache", progress=False)
    root = tmp_path / "mine"
    import shutil

    shutil.copytree(tmp_path / "cache" / spec.digest(), root)
    data = read_dataset(root)
    row = int(np.flatnonzero(data.images["img_obj_left"] != "")[-1])
    victim = root / data.images["img_obj_left"][row]
    raw = bytearray(victim.read_bytes())
    idat = raw.index(b"IDAT")
    raw[idat + 20: idat + 24] = bytes(b ^ 0xFF for b in raw[idat + 20: idat + 24])
    os.chmod(victim, 0o644)
    victim.write_bytes(bytes(raw))
    assert cv2.imread(str(victim)) is None and read_dataset(root) is not None  # the size check cannot see it
    return root, str(data.sample_id[row])


@pytest.mark.slow
def test_a_broken_png_in_a_users_data_set_is_one_error_line(tmp_path, cli_env):
    root, sample = _broken_png_set(tmp_path)
    for task in ("describe", "pipeline"):
        out = subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", f"task={task}", "data=directory",
                              f"data.root={root}", "progress=false", f"hydra.run.dir={tmp_path / task}"],
                             capture_output=True, text=True, env=cli_env, timeout=600)
        assert out.returncode == 2, out.stderr
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert lines[-1].startswith("error: ") and "Traceback" not in out.stderr, out.stderr
        assert f"row sample_id='{sample}', column 'img_obj_left': image cannot be decoded" in lines[-1]
