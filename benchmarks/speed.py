"""Normals per second and peak memory on a 100,000-point cloud, one fresh process per method.

``python benchmarks/speed.py [--threads 2] [--out results/speed.md]``. AdaFit presets without a
shipped checkpoint are timed with untrained weights (same cost). Not a test: timings vary.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHILD = r"""
import json, resource, sys, time
import numpy as np
import torch
torch.set_num_threads(int(sys.argv[3]))
from adafit.data.benchmark import Benchmark
from adafit.normals import estimate_normals
method, ckpt, nq, batch = sys.argv[1], sys.argv[2], int(sys.argv[5]), int(sys.argv[6])
name, precision = (method[:-len("+bfloat16")], "bfloat16") if method.endswith("+bfloat16") else (method, "float32")
name, gate = (name[:-len("+everywhere")], "never") if name.endswith("+everywhere") else (name, None)
pts = Benchmark().load("cow", "none").points
query = None if nq <= 0 else np.linspace(0, len(pts) - 1, nq).astype(int)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
estimate_normals(pts, ckpt if ckpt != "-" else name, k=None if method.startswith("adafit") else int(sys.argv[4]), query=query,
                 batch_size=batch or None, gate=gate, **({"precision": precision} if name.startswith("adafit") else {}))
dt = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
n = len(pts) if query is None else len(query)
print(json.dumps({"seconds": dt, "normals": n, "normals_per_s": n / dt, "peak_rss_mb": peak / 1024}))
"""


#: Where the network's time goes (adafit-lite at the points it runs on), on spread queries of the same cloud: each part timed on its own.
BREAKDOWN = r"""
import json, sys, time
import numpy as np
import torch
torch.set_num_threads(int(sys.argv[1]))
from scipy.spatial import cKDTree
from adafit.data.benchmark import Benchmark
from adafit.geometry.jet import fit_jet
from adafit.geometry.ordering import spatial_order
from adafit.geometry.patches import extract_patches
from adafit.inference import ADAFIT_BATCH, KNN_CHUNK
from adafit.model.checkpoint import load_model
from adafit.model.fit import height_field_patches
from adafit.model.network import SharedMLP
from adafit.model.registry import resolve_checkpoint
pts = Benchmark().load("cow", "none").points
n = int(sys.argv[2])
idx = np.linspace(0, len(pts) - 1, n).astype(int)
idx = idx[spatial_order(pts[idx])]  # the order inference searches them in
net, cfg, _ = load_model(resolve_checkpoint("adafit-lite"))
net.fuse_batchnorm_().use_fused_kernels_()
fused = {m: m._fused for m in net.modules() if isinstance(m, SharedMLP)}
import copy
half = copy.deepcopy(net).use_bfloat16_()
t = {"kNN search and patches": 0.0, "PCA frames": 0.0, "network, float32 (fused kernels)": 0.0,
     "network, bfloat16 (fused kernels)": 0.0, "network, float32 (plain layers)": 0.0, "jet fit": 0.0}
tree = cKDTree(pts)
with torch.inference_mode():
    for c in range(0, n, KNN_CHUNK):
        t0 = time.perf_counter()
        patches = extract_patches(pts, idx[c:c + KNN_CHUNK], 512, tree=tree, dtype=torch.float32).points
        t["kNN search and patches"] += time.perf_counter() - t0
        for s in range(0, len(patches), ADAFIT_BATCH):
            p = patches[s:s + ADAFIT_BATCH]
            t0 = time.perf_counter()
            local, _ = height_field_patches(p)
            t1 = time.perf_counter()
            pred = net(local)
            t2 = time.perf_counter()
            for m in fused:
                m._fused = None
            net(local)
            for m, f in fused.items():
                m._fused = f
            t3 = time.perf_counter()
            half(local)
            t3b = time.perf_counter()
            fit_jet(local[:, :pred.weights.shape[1]] @ pred.rotation + pred.offsets, pred.weights, order=net.cfg.jet_order,
                    ridge=pred.ridge)
            t4 = time.perf_counter()
            t["PCA frames"] += t1 - t0
            t["network, float32 (fused kernels)"] += t2 - t1
            t["network, float32 (plain layers)"] += t3 - t2
            t["network, bfloat16 (fused kernels)"] += t3b - t3
            t["jet fit"] += t4 - t3b
print(json.dumps({k: v * 100000 / n for k, v in t.items()}))
"""


def untrained_checkpoint(preset: str, path: Path) -> Path:
    from adafit.model.checkpoint import save_checkpoint
    from adafit.model.config import AdaFitConfig
    from adafit.model.network import AdaFitNet

    cfg = AdaFitConfig.from_yaml(preset)
    save_checkpoint(path, AdaFitNet(cfg.model).eval(), cfg)
    return path


def main() -> int:
    from adafit.model.registry import available_models
    from evaluation.normals import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--k", type=int, default=128, help="k of the classical methods")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "speed.md")
    ap.add_argument("--adafit-queries", type=int, default=5000,
                    help="normals timed for the paper-size 'adafit' preset (all 100,000 take long on a CPU)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each shipped AdaFit model, alternating (median reported)")
    ap.add_argument("--breakdown-queries", type=int, default=20000, help="queries of the time breakdown")
    args = ap.parse_args()
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    from adafit.inference import native_bfloat16

    bf16 = "this CPU's bfloat16 dot products" if native_bfloat16() else "emulated: this CPU has no bfloat16 dot products"
    rows = []
    # The shipped model and Open3D's PCA alternate, so that a drift of the machine's speed hits both alike.
    plan = [(m, 0) for _ in range(args.repeats) for m in ("adafit-lite", "adafit-lite+bfloat16", "adafit-lite+everywhere", "open3d")]
    plan += [("pca", 0), ("jet", 0)]
    times: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for method, batch in plan:
            ckpt, note = "-", ""
            if method.startswith("adafit") and method.removesuffix("+bfloat16").removesuffix("+everywhere") not in available_models():
                ckpt, note = str(untrained_checkpoint(method, Path(tmp) / f"{method}.pt")), "untrained weights"
            nq = args.adafit_queries if method == "adafit" else 0
            res = subprocess.run([sys.executable, "-c", CHILD, method, ckpt, str(args.threads), str(args.k), str(nq), str(batch)],
                                 capture_output=True, text=True, env=env, cwd=ROOT, check=False)
            if res.returncode != 0:
                print(res.stderr, file=sys.stderr)
                return 1
            r = json.loads(res.stdout.strip().splitlines()[-1])
            label = {"adafit-lite": "adafit-lite (the default: gate=3, float32)",
                     "adafit-lite+bfloat16": f"adafit-lite, gate=3, precision=bfloat16 ({bf16})",
                     "adafit-lite+everywhere": "adafit-lite, the network at every point (gate=never)"}.get(method, method)
            r.update(method=label if method.startswith("adafit") else f"{method} (k={args.k})", note=note)
            print(f"{r['method']}: {r['seconds']:.1f} s, {r['normals_per_s']:.0f} normals/s, peak {r['peak_rss_mb']:.0f} MB", flush=True)
            times.setdefault(r["method"], []).append(r["seconds"])
            if len(times[r["method"]]) == 1:
                rows.append(r)
    for r in rows:
        ts = sorted(times[r["method"]])
        if len(ts) > 1:
            r["seconds"] = ts[len(ts) // 2]
            r["normals_per_s"] = r["normals"] / r["seconds"]
            r["note"] = (r["note"] + "; " if r["note"] else "") + f"median of {len(ts)} runs, " + " / ".join(f"{t:.1f}" for t in ts) + " s"
    md = ["# Speed: normals of a 100,000-point cloud (benchmark shape cow, clean)", "",
          f"Command: `python benchmarks/speed.py --threads {args.threads} --repeats {args.repeats}`  ", f"Machine: {machine_line()}, "
          f"{args.threads} threads", "",
          "Each method in a fresh process; the time includes the kNN search and input checks. The classical "
          "methods and the shipped model estimate all 100,000 normals. Peak RSS is that of the first run. The "
          "default (adafit.gate) measures PCA's neighbourhoods (k=\"auto\") at every point and runs the network only "
          "where they are thicker than the cloud's typical one, on half its patch where the cloud has no noise to "
          "speak of (clean cow has none: adafit.gate.gate_patch). The breakdown below is of the whole patch.", "",
          "| method | normals | seconds | normals / s | peak RSS (MB) | note |", "|---|---|---|---|---|---|"]
    md += [f"| {r['method']} | {r['normals']} | {r['seconds']:.1f} | {r['normals_per_s']:.0f} | {r['peak_rss_mb']:.0f} | {r['note']} |"
           for r in rows]
    res = subprocess.run([sys.executable, "-c", BREAKDOWN, str(args.threads), str(args.breakdown_queries)],
                         capture_output=True, text=True, env=env, cwd=ROOT, check=False)
    if res.returncode != 0:
        print(res.stderr, file=sys.stderr)
        return 1
    parts = json.loads(res.stdout.strip().splitlines()[-1])
    # the total counts the network as the default runs it here
    aside = {"network, float32 (plain layers)", "network, bfloat16 (fused kernels)"}
    used = sum(v for k, v in parts.items() if k not in aside)
    md += ["", "## Where the network's time goes", "",
           f"Each part timed on its own over {args.breakdown_queries:,} spread queries of the same cloud, scaled to 100,000 "
           f"normals, in one thread of work on torch's {args.threads} threads (the full run gives each thread its own "
           "chunks). "
           "The plain-layer network is the same model without the oneDNN fused linear + ReLU kernels "
           "(same outputs); it and the network in bfloat16 (``precision=\"bfloat16\"``) are timed for comparison "
           "and not counted in the total.", "",
           "| part | seconds per 100,000 normals | share |", "|---|---|---|"]
    md += [f"| {k} | {v:.1f} | {'' if k in aside else f'{100 * v / used:.0f}%'} |" for k, v in parts.items()]
    ranked = sorted((k for k in parts if k not in aside), key=parts.get, reverse=True)
    md += ["", f"What limits it, largest first: {', '.join(f'{k} ({100 * parts[k] / used:.0f}%)' for k in ranked)}. "
           "The network's cost is its per-point layers, most over the 512-point input patch; the kNN search is "
           "exact, over 512 neighbours."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
