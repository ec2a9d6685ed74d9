"""acesel-bench: the mapping benchmark (`acesel_lab.bench.cli` is the command).

    cli      arguments and the choice of mode
    single   one scene: per-stage latency and accuracy per preset, strategy and seed
    plan     scene families: which runs to do and what they change from the preset
    families scene families: training and evaluating the runs, resuming finished ones
    outputs  scene families: bench.md, the CSV files, the plots and the printed summary
    report   aggregation over seeds, Markdown tables, CSV text and plots (pure functions)
"""
