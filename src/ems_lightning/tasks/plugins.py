"""``plugins`` task: every registry with its entries and where each came from."""

from __future__ import annotations

import json

from ..errors import ConfigError
from ..plugins import load_config_plugins
from ..registry import ALL_REGISTRIES


def run_plugins(cfg) -> dict:
    fmt = cfg.get("format", "text")
    if fmt not in ("text", "json"):
        raise ConfigError(f"format must be one of ['text', 'json'], got {fmt!r}")
    load_config_plugins(cfg.get("plugins"))
    table = {name: reg.names() for name, reg in ALL_REGISTRIES.items()}
    if fmt == "json":
        print(json.dumps(table, indent=2))
        return table
    for name, reg in ALL_REGISTRIES.items():
        print(f"{name} ({len(reg)})")
        if not len(reg):
            print("  (none yet)")
        for entry in reg.entries():
            print(f"  {entry.name:<24} {entry.module:<44} [{entry.origin}]")
    return table
