"""Sites: many cells of one place, each an ordinary map, under one manifest.

Mapping: `partition` cuts the mapping frames into cells, `mapping` maps the cells (`cell_task`
is what one cell's task does, `runners` where the tasks run: Ray or this process), `plots` draws
the partition. The folder: `manifest` reads (as untrusted input) and writes it. Queries:
`retrieval` holds the global descriptors that choose cells, `localizer` localizes against the
chosen cells. This layer sits above data/ and below ros/ and cli/; Ray is imported inside
functions only.
"""
