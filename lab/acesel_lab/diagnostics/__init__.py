"""One-off measurements and probes, each run as `python -m acesel_lab.diagnostics.NAME --help`.

    bench_encoder             encoder time per frame on this CPU
    bench_head                head training time per iteration, query time of finished maps
    bench_node                the `localizer` node over DDS: latency, pose rate, memory
    bench_solver              PnP solver backends on synthetic correspondence sets
    encoder_probe             how view-consistent an encoder's features are
    gate_lab                  sequence gating on a real map, gate off and on
    head_recipes              head training recipes at equal training time
    head_vs_lookup            the map's head against a nearest-neighbour feature lookup
    lighting_occluders_split  which query condition costs what on a family map
    minutes_curve             map quality per minute of mapping
    node_lifecycle_rss        node memory over repeated configure/cleanup cycles
    query_inliers             why queries fail: predictions or solver
    sampling_overlay          the sampling overlay of a trained map
"""
