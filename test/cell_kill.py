"""A cell task that ends its own Ray worker process partway through one cell's first attempt,
as a worker killed while training would: test_site_ray puts `run_cell` in place of the product's
(site/runners.py) and names the cell and a marker file in KILL_ENV through the Ray runtime
environment. The first attempt at that cell (while the marker does not exist; it is created,
holding the worker's pid) leaves a partial temporary beside the map and exits at the start of
its first head's training; every other task is the product's own."""
from __future__ import annotations

import os
from pathlib import Path

from acesel_ros.core import trainer
from acesel_ros.site import cell_task

KILL_ENV = "ACESEL_TEST_KILL_CELL"  # "CELL:MARKER"


def run_cell(task: cell_task.CellTask) -> cell_task.CellResult:
    cell, _, marker = os.environ.get(KILL_ENV, "").partition(":")
    if task.name != cell or not marker or os.path.exists(marker):
        return cell_task.run_cell(task)

    def killed_head(*args, **kwargs):
        Path(marker).write_text(str(os.getpid()))
        p = Path(task.map_path)
        (p.parent / f".{p.name}.{os.getpid()}.00000000{p.suffix}").write_bytes(b"partial")
        os._exit(1)

    train_map = trainer.train_map

    def killing_train_map(*args, **kwargs):
        return train_map(*args, **{**kwargs, "new_head": killed_head})

    trainer.train_map = killing_train_map
    try:
        return cell_task.run_cell(task)
    finally:
        trainer.train_map = train_map
