"""Time pygel3d's local-separator skeleton on the graphs written by the Rust test `bench_vs_pygel`.

    CARGO_TARGET_DIR=/work/main/target cargo test --release --workspace bench_vs_pygel -- --ignored --nocapture
    python3 nodes/src/curve_skeleton/bench_pygel.py
"""
import glob
import os
import time

from pygel3d import graph

for path in sorted(glob.glob("/tmp/t4d_bench_*.graph")):
    g = graph.load(path)
    n = len(g.nodes())
    if n > 20000 and not os.environ.get("PYGEL_BIG"):
        print(f"PYGEL {path}: {n} vertices, skipped (≈ 600 s; set PYGEL_BIG=1)")
        continue
    t0 = time.perf_counter()
    skel, mapping = graph.LS_skeleton_and_map(g)
    dt = time.perf_counter() - t0
    print(f"PYGEL {path}: {n} vertices, LS_skeleton_and_map {dt:.3f} s, {len(skel.nodes())} skeleton nodes")
