"""Renders, references and sweeps on a Dask cluster (``--scheduler``): the address and the
cluster it names (``connect``), the tasks a worker runs on its cached pipelines (``tasks``),
and the client's side, which splits a render into sample ranges and merges their sums
(``render``). Nothing here is imported unless ``--scheduler`` is given."""
