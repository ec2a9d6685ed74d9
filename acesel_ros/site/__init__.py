"""Sites: many cells of one place, each an ordinary map, under one manifest.

Mapping: `partition` cuts the mapping frames into cells, `mapping` maps the cells (`cell_task`
is what one cell's task does, `runners` where the tasks run: Ray or this process), `plots` draws
the partition. The folder: `manifest` reads (as untrusted input) and writes it. Retrieval:
`describe` makes the global descriptors (mapping frames and queries alike), `retrieval_file`
writes the site's file of them (and `pooled` a cell task's pooled vectors, `tensor_checks` the
checks of both when read back), `retrieval` reads it back and chooses the cells a query shows.
Queries: `localizer` localizes against the chosen cells, within the limits of `options`. This
layer sits above data/ and below ros/ and cli/; Ray is imported inside functions only.
"""
