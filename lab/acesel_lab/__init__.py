"""acesel_lab: the research side of acesel_ros, installed apart from the product.

Synthetic worlds (`acesel_lab.scenes`), encoder pretraining (`acesel_lab.pretrain`), the
sampling benchmark (`acesel_lab.bench`), the demo (`acesel_lab.demo`) and diagnostics run
with `python -m acesel_lab.diagnostics.NAME`. The product (`acesel_ros`) never imports it.
"""

__version__ = "0.1.0"
