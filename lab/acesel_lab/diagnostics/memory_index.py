"""Scene memory search: the product's exact search against faiss indexes, side by side.

    python -m acesel_lab.diagnostics.memory_index [--rows 50000,200000,500000] [--frames 30]
        [--queries 3] [--repeats 2] [--cache runs/memory_index] [--only exact,product,ivf,hnsw16] [--nprobe 8,16,32]
        [--full-training]

Realistic keys: a generated room (`generate_scene`, 640x480) is encoded by the shipped encoder,
every stride-8 cell of its mapping frames is a row (its coordinate the cell's depth point), the
rows are whitened onto 32 dimensions by the product's `memory_keys` (the `budget` preset's
memory_dims) and stored as int8 as a map stores them. Query keys are every cell of the scene's
query frames (other viewpoints of the same room), M = 4800 per frame. Where N exceeds the real
rows, the rest are real rows' keys jittered (unit noise of norm 0.5 added, renormalised,
requantised; cosine ~0.9 with their source, the source's coordinate): the output says how many.

"exact" is the product's exact search (`SceneMemory.exact_nearest`), "product index" is the
product's index (`SceneMemory.search_index`, `indexed_nearest`) at every N, though `nearest`
only uses it from INDEX_MIN_ROWS rows; the other rows are faiss options built here (flat
inner product, IVFFlat with sqrt(N) and 4 sqrt(N) lists, IVF with 8-bit scalar-quantised rows,
HNSW with M = 16 / 32 and efSearch 16, 32, 64).

Per N and method: recall@1 against the exact search (share of query cells given the exact
nearest row, or a row of the same similarity), the mean similarity gap (exact best cosine minus
the returned row's), the share whose returned coordinate is within 5 cm of the exact row's
(cells with depth), the median time of one query frame's search (M = 4800, from features, the
whitening included for every method), the build time (what a load would pay) and the index's
memory. torch and faiss both run at --threads threads.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from acesel_ros.cli.common import run_main
from acesel_ros.core.buffer import encode
from acesel_ros.core.encoder import feature_centres, load_encoder
from acesel_ros.core.prepared import backproject, prepare
from acesel_ros.core.scene_memory import (INDEX_MIN_ROWS, IVF_ITERATIONS, IVF_TRAIN_PER_LIST, KEY_SCALE,
                                          SceneMemory, memory_keys)
from acesel_ros.data.ace_layout import read_ace_folder

DIMS = 32


def encoded_scene(cache: Path, frames: int, queries: int, seed: int):
    """(mapping feats N x C fp16, their coords N x 3 (nan without depth), query feats list of
    M x C fp16), cached under `cache`."""
    from tqdm import tqdm
    from acesel_lab.scenes.synthetic import generate_scene

    f = cache / f"encoded_f{frames}_q{queries}_s{seed}.pt"
    if f.is_file():
        return torch.load(f, weights_only=True)
    scene = cache / f"scene_f{frames}_q{queries}_s{seed}"
    if not (scene / "test").is_dir():
        t0 = time.perf_counter()
        generate_scene(scene, seed=seed, n_train=frames, n_test=queries, height=480)
        print(f"generated {frames}+{queries} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    encoder, _ = load_encoder(None, "cpu")
    feats, coords, qfeats = [], [], []
    for fr in tqdm(read_ace_folder(scene, "train"), desc="encode mapping frames", leave=False):
        pf = prepare(fr, 480)
        x = encode(encoder, pf.grey, "cpu")
        c, h, w = x.shape
        pix = feature_centres(h, w).reshape(-1, 2).numpy().astype(np.float64)
        xyz, ok = backproject(pix, pf.depth, pf.K, pf.c2w)
        xyz = np.where(ok[:, None], xyz, np.nan)
        feats.append(x.reshape(c, -1).T.half())
        coords.append(torch.from_numpy(xyz).float())
    for fr in tqdm(read_ace_folder(scene, "test"), desc="encode query frames", leave=False):
        pf = prepare(fr, 480)
        x = encode(encoder, pf.grey, "cpu")
        qfeats.append(x.reshape(x.shape[0], -1).T.half())
    out = (torch.cat(feats), torch.cat(coords), qfeats)
    torch.save(out, f)
    return out


def jittered(keys: torch.Tensor, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """n keys: real keys (int8) with unit noise of norm 0.5 added, renormalised, requantised;
    and the index of each one's source row."""
    src = torch.from_numpy(rng.integers(0, len(keys), n))
    noise = F.normalize(torch.from_numpy(rng.standard_normal((n, keys.shape[1])).astype(np.float32)), dim=1)
    k = F.normalize(keys[src].float() / KEY_SCALE + 0.5 * noise, dim=1)
    return (k * KEY_SCALE).round().clamp(-127, 127).to(torch.int8), src


def med_ms(fn, qs, repeats: int) -> tuple[float, float, list]:
    """Median wall ms and median process CPU ms (all threads) of fn(q) over every query frame,
    `repeats` times; and the last pass's outputs. On shared cores the CPU time is the steadier
    figure: wall time on an idle machine is about CPU time / threads."""
    fn(qs[0])  # warm-up (and lazy builds)
    ts, cs, outs = [], [], []
    for r in range(repeats):
        outs = []
        for q in qs:
            t0, c0 = time.perf_counter(), time.process_time()
            outs.append(fn(q))
            ts.append((time.perf_counter() - t0) * 1000)
            cs.append((time.process_time() - c0) * 1000)
    return float(np.median(ts)), float(np.median(cs)), outs


def faiss_methods(d: int, n: int, only: set[str], nprobes, full_training: bool):
    """(name, build(keys float32 numpy) -> index, [(setting name, set(index))]). IVF k-means:
    faiss's default (256 rows per list, 25 iterations) with `full_training`, else the product's
    (IVF_TRAIN_PER_LIST rows per list, IVF_ITERATIONS iterations)."""
    import faiss

    ip = faiss.METRIC_INNER_PRODUCT
    out = []
    if "flat" in only:
        out.append(("flat IP f32", lambda x: _added(faiss.IndexFlatIP(d), x), [("", None)]))
    root = int(round(math.sqrt(n)))

    def trained(idx, x):
        if not full_training:  # the product's bounded k-means (a load pays it)
            idx.cp.max_points_per_centroid = IVF_TRAIN_PER_LIST
            idx.cp.niter = IVF_ITERATIONS
        idx.cp.seed = 1234
        faiss.omp_set_num_threads(1)  # as the product trains (two OpenMP runtimes: see scene_memory)
        idx.train(x)
        faiss.omp_set_num_threads(torch.get_num_threads())
        return _added(idx, x)

    for nlist in (root, 4 * root):
        def ivf(x, nlist=nlist):
            return trained(faiss.IndexIVFFlat(faiss.IndexFlatIP(d), d, nlist, ip), x)

        def sq8(x, nlist=nlist):
            return trained(faiss.IndexIVFScalarQuantizer(faiss.IndexFlatIP(d), d, nlist,
                                                         faiss.ScalarQuantizer.QT_8bit, ip), x)

        probes = [(f"nprobe {p}", (lambda p: lambda i: setattr(i, "nprobe", p))(p)) for p in nprobes]
        if "ivf" in only:
            out.append((f"IVFFlat {nlist}", ivf, probes))
        if "sq8" in only and nlist == 4 * root:
            out.append((f"IVF-SQ8 {nlist}", sq8, probes))
    for m in (16, 32):
        if "hnsw" in only or f"hnsw{m}" in only:
            def hnsw(x, m=m):
                return _added(faiss.IndexHNSWFlat(d, m, ip), x)
            efs = [(f"efSearch {e}", (lambda e: lambda i: setattr(i.hnsw, "efSearch", e))(e)) for e in (16, 32, 64)]
            out.append((f"HNSW M={m}", hnsw, efs))
    return out


def _added(idx, x):
    idx.add(x)
    return idx


def index_bytes(idx) -> int:
    """The index's size as faiss writes it (a measure of its memory; maps never carry it)."""
    import faiss
    return int(faiss.serialize_index(idx).nbytes)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", default="50000,200000,500000")
    p.add_argument("--frames", type=int, default=30, help="mapping frames (4800 rows each)")
    p.add_argument("--queries", type=int, default=3, help="query frames (4800 query cells each)")
    p.add_argument("--repeats", type=int, default=2, help="timing passes over the query frames")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--cache", default="runs/memory_index")
    p.add_argument("--only", default="exact,product,ivf,hnsw16",
                   help="of exact,product,flat,ivf,sq8,hnsw16,hnsw32 (hnsw: both)")
    p.add_argument("--nprobe", default="8,16,32", help="IVF settings tried")
    p.add_argument("--full-training", action="store_true",
                   help="IVF k-means as faiss's default (256 rows per list, 25 iterations), not the product's")
    args = p.parse_args(argv)
    nprobes = [int(x) for x in args.nprobe.split(",")]
    import faiss
    from tqdm import tqdm

    torch.set_num_threads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    only = set(args.only.split(","))
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    print(f"torch {torch.__version__} ({torch.get_num_threads()} threads), faiss {faiss.__version__} "
          f"({faiss.omp_get_max_threads()} threads)", flush=True)
    feats, coords, qfeats = encoded_scene(cache, args.frames, args.queries, args.seed)
    rng = np.random.default_rng(0)
    perm = torch.from_numpy(rng.permutation(len(feats)))
    feats, coords = feats[perm], coords[perm]
    white, _ = memory_keys(feats[:50_000].float(), DIMS, rng)
    real = torch.cat([memory_keys(feats[s:s + 50_000].float(), DIMS, rng, white)[1]
                      for s in range(0, len(feats), 50_000)])
    ns = [int(x) for x in args.rows.split(",")]
    extra_keys, src = jittered(real, max(0, max(ns) - len(real)), rng)
    all_keys = torch.cat([real, extra_keys])
    all_coords = torch.cat([coords, coords[src]])
    qs = [q.float() for q in qfeats]
    print(f"{len(real)} real rows ({args.frames} mapping frames), {len(qs)} query frames x {len(qs[0])} cells, "
          f"d = {DIMS}", flush=True)
    rows = []  # (N, method, setting, recall, gap, coord5cm, wall ms, CPU ms, build s, MB)
    for n in ns:
        mem = SceneMemory(white.mean, white.proj, all_keys[:n].contiguous(), all_coords[:n].contiguous())
        kf = (mem.keys.float() / KEY_SCALE).numpy()
        note = f"{max(0, n - len(real))} jittered" if n > len(real) else "all real"
        print(f"N = {n} ({note})", flush=True)
        t0 = time.perf_counter()
        mem._search_keys(torch.device("cpu"))
        exact_build = time.perf_counter() - t0
        ms, cpu, ex = med_ms(mem.exact_nearest, qs, args.repeats)
        exact = torch.cat(ex)
        qk = torch.cat([mem.query_keys(q) for q in qs])
        kt = torch.from_numpy(kf)
        best = (qk * kt[exact]).sum(1)
        ex_xyz = mem.coords[exact]
        has = torch.isfinite(ex_xyz).all(1)

        def scores(idx):
            idx = idx.clamp(min=0)
            sim = (qk * kt[idx]).sum(1)
            hit = (idx == exact) | (sim >= best - 1e-6)
            near = ((mem.coords[idx] - ex_xyz).norm(dim=1) < 0.05)[has]
            return float(hit.float().mean()), float((best - sim).mean()), float(near.float().mean())

        if "exact" in only:
            rows.append((n, "exact (product)", "", 1.0, 0.0, 1.0, ms, cpu, exact_build, (DIMS + 1) * 4 * kt.shape[0] / 1e6))
            print(f"  exact: {ms:.0f} ms wall, {cpu:.0f} ms CPU", flush=True)
        if "product" in only:  # the product's index (SceneMemory.search_index), at every N
            prod = SceneMemory(mem.mean, mem.proj, mem.keys, mem.coords)
            t0 = time.perf_counter()
            index = prod.search_index()
            bt = time.perf_counter() - t0
            pms, pcpu, outs = med_ms(lambda q: prod.indexed_nearest(q, index), qs, args.repeats)
            r, g, c = scores(torch.cat(outs))
            setting = f"{index.nlist} / {index.nprobe}" + ("" if n >= INDEX_MIN_ROWS else " (unused)")
            rows.append((n, "product index", setting, r, g, c, pms, pcpu, bt, index_bytes(index) / 1e6))
            print(f"  product index ({setting}): recall {r:.3f} gap {g:.4f} coord5cm {c:.3f} {pms:.0f} ms wall "
                  f"{pcpu:.0f} ms CPU build {bt:.1f} s", flush=True)
            del prod, index
        for name, build, settings in tqdm(faiss_methods(DIMS, n, only, nprobes, args.full_training), desc=f"N={n}", leave=False):
            t0 = time.perf_counter()
            idx = build(kf)
            bt = time.perf_counter() - t0
            mb = index_bytes(idx) / 1e6
            for sname, setter in settings:
                if setter is not None:
                    setter(idx)
                ms, cpu, outs = med_ms(lambda q, idx=idx: idx.search(mem.query_keys(q).numpy(), 1)[1][:, 0], qs,
                                       args.repeats)
                r, g, c = scores(torch.from_numpy(np.concatenate(outs)).long())
                rows.append((n, name, sname, r, g, c, ms, cpu, bt, mb))
                tqdm.write(f"  {name} {sname}: recall {r:.3f} gap {g:.4f} coord5cm {c:.3f} {ms:.0f} ms wall {cpu:.0f} ms CPU "
                           f"build {bt:.1f} s {mb:.1f} MB")
            del idx
    print()
    print(f"{'N':>7} {'method':16} {'setting':18} {'recall@1':>8} {'sim gap':>8} {'coord<5cm':>9} "
          f"{'wall ms':>8} {'CPU ms':>8} {'build s':>7} {'MB':>6}")
    for n, name, sname, r, g, c, ms, cpu, bt, mb in rows:
        print(f"{n:7d} {name:16} {sname:18} {r:8.3f} {g:8.4f} {c:9.3f} {ms:8.1f} {cpu:8.1f} {bt:7.2f} {mb:6.1f}")
    return 0


def main(argv=None) -> int:
    return run_main("memory_index", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
