"""Sites: many cells of one place, each an ordinary map, under one manifest.

`partition` cuts the mapping frames into cells, `manifest` reads (untrusted) and writes the
site folder, `mapping` maps the cells (on Ray, or in this process), `cell_task` is what one
cell's task does and `runners` where the tasks run, `plots` draws the partition. This layer
sits above data/ and below ros/ and cli/; Ray is imported inside functions only.
"""
