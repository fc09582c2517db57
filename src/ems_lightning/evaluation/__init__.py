"""Per-view evaluation of each pipeline stage (used by the ``evaluate`` task).

Each stage module has ``build(cfg, datamodule)`` (the strategies the stage needs, from the registries; those with a
``fit`` method are fitted on the training split),
``evaluate_view(built, view, cfg) -> row`` (one CSV row: a dict of numbers) and
``metric_keys(cfg)`` (the row keys averaged into ``metrics.json``).
"""
