"""TPS-RPM on the Chui-Rangarajan synthetic tests (fish, Chinese character), with pycpd as a peer.

Error = mean over template points of |f(x_a) - y_a| against the clean target
(Chui and Rangarajan, CVIU 2003). All 100 trials of a level are matched as one
batch; pycpd (DeformableRegistration, alpha=beta=2, tolerance 1e-8, 1000 iterations)
runs on the first ``--cpd-trials`` trials of each level because it is slow.

    python benchmarks/tps_rpm_chui.py [--threads 1] [--cpd-trials 10] [--plot docs/figures/tps_rpm_chui.png]
    python benchmarks/tps_rpm_chui.py --device cuda --cpd-trials 0 --plot ""   # a GPU, where there is one
    python benchmarks/tps_rpm_chui.py --cpd-trials 0 --plot "" --config '{"lambda1": 2.0}'   # another setting
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.matching import TPSRPM

DATA = Path("/work/shared/data/chui_rangarajan_synthetic")
TESTS = (("def", 5), ("noise", 6), ("outlier", 5))
# Chui's Matlab TPS-RPM (cMIX, mix-rpm), fish, first five trials per level, and its time per match.
ORIGINAL = {
    ("def", i + 1): v for i, v in enumerate((0.0034, 0.0058, 0.0068, 0.0123, 0.0557))
} | {("outlier", i + 1): v for i, v in enumerate((0.0055, 0.0312, 0.0132, 0.0145, 0.0169))}
ORIGINAL_S = 2.5


def load(shape: str, test: str, level: int):
    x = np.loadtxt(DATA / f"{shape}_template_x1.txt")
    y = np.loadtxt(DATA / f"{shape}_{test}_{level}_y2a.txt")
    y = y.reshape(100, -1, 2)
    if test == "noise":
        truth = np.loadtxt(DATA / f"{shape}_noise_{level}_y2.txt").reshape(100, -1, 2)
    else:  # outliers are appended after the inliers
        truth = y[:, : len(x)]
    return x, y, truth


def run_cpd(x, y, truth, n):
    from pycpd import DeformableRegistration

    errs, t0 = [], time.perf_counter()
    for k in range(n):  # pycpd has no batch mode
        reg = DeformableRegistration(X=y[k], Y=x, alpha=2, beta=2, tolerance=1e-8, max_iterations=1000)
        ty, _ = reg.register()
        errs.append(np.linalg.norm(ty - truth[k], axis=1).mean())
    return np.array(errs), (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cpd-trials", type=int, default=10)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--device", default="cpu", help="torch device, e.g. cuda (timings synchronise it)")
    ap.add_argument("--plot", default="docs/figures/tps_rpm_chui.png")
    ap.add_argument("--only", default=None, help="run one level, e.g. chinese:outlier:5")
    ap.add_argument("--config", default="{}", help='TPSRPM settings as JSON, e.g. \'{"lambda1": 2.0}\'')
    ap.add_argument("--plot-from", default=None, help="redraw the plot from a saved printout of this script")
    args = ap.parse_args()
    if args.plot_from:
        rows = []
        for line in Path(args.plot_from).read_text().splitlines():
            f = line.split()
            if len(f) == 13 and f[0] in ("fish", "chinese"):
                rows.append((f[0], f[1], int(f[2]), *map(float, f[3:])))
        plot(rows, args.plot)
        return
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    dev = torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    matcher = TPSRPM(**json.loads(args.config))  # one configuration for every level and both shapes
    rows = []
    print(f"threads={args.threads} dtype={args.dtype} device={dev} config: {matcher.extra_repr()}")
    hdr = (f"{'shape':8s}{'test':8s}{'lvl':>4s}{'ours100':>9s}{'ours5':>8s}{'orig5':>8s}{'cpd':>8s}{'ours10':>8s}"
           f"{'cpd/ours':>9s}{'ms/match':>9s}{'cpd ms':>8s}{'speedup':>8s}{'KxN MB':>8s}")
    print(hdr)
    for shape in ("fish", "chinese"):
        for test, levels in TESTS:
            for level in range(1, levels + 1):
                if args.only and args.only != f"{shape}:{test}:{level}":
                    continue
                x, y, truth = load(shape, test, level)
                model = torch.tensor(x, dtype=dtype, device=dev).expand(100, -1, -1).contiguous()
                scene = torch.tensor(y, dtype=dtype, device=dev)
                with torch.no_grad():
                    matcher(model[:2], scene[:2])  # warm-up
                    sync()
                    t0 = time.perf_counter()
                    res = matcher(model, scene)
                    sync()
                    ms = (time.perf_counter() - t0) / 100 * 1e3
                err = (res.warped.double().cpu() - torch.tensor(truth)).norm(dim=-1).mean(-1).numpy()
                cpd_err, cpd_s = run_cpd(x, y, truth, args.cpd_trials) if args.cpd_trials else (np.array([np.nan]), 0)
                orig = ORIGINAL.get((test, level), np.nan) if shape == "fish" else np.nan
                n_cpd = max(len(cpd_err), 1)
                mb = x.shape[0] * y.shape[1] * torch.finfo(dtype).bits / 8 / 2**20
                row = (shape, test, level, err.mean(), err[:5].mean(), orig, cpd_err.mean(), err[:n_cpd].mean(),
                       cpd_err.mean() / err[:n_cpd].mean(), ms, cpd_s * 1e3, ORIGINAL_S * 1e3 / ms, mb)
                rows.append(row)
                print(f"{shape:8s}{test:8s}{level:4d}{row[3]:9.4f}{row[4]:8.4f}{row[5]:8.4f}{row[6]:8.4f}{row[7]:8.4f}"
                      f"{row[8]:9.2f}{row[9]:9.1f}{row[10]:8.0f}{row[11]:8.0f}{row[12]:8.3f}", flush=True)
    if args.plot and not args.only:
        plot(rows, args.plot)


def plot(rows, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), squeeze=False)
    for i, shape in enumerate(("fish", "chinese")):
        for j, (test, _) in enumerate(TESTS):
            sel = [r for r in rows if r[0] == shape and r[1] == test]
            lv = [r[2] for r in sel]
            ax = axes[i][j]
            ax.plot(lv, [r[3] for r in sel], "o-", label="TPSRPM (100 trials)")
            ax.plot(lv, [r[6] for r in sel], "s--", label="pycpd (subset)")
            if shape == "fish":
                ax.plot(lv, [r[5] for r in sel], "^:", label="Chui Matlab (5 trials)")
            ax.set_title(f"{shape} / {test}")
            ax.set_xlabel("level")
            ax.set_ylabel("mean error")
            ax.legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"plot: {path}")


if __name__ == "__main__":
    main()
