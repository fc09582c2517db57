"""Print the scalars of a run's TensorBoard event files (tags with a prefix), one line per tag.

Usage:
    .venv/bin/python tools/tb_scalars.py RUN_DIR [--prefix val/]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--prefix", default="val/")
    args = parser.parse_args()
    files = sorted(args.run_dir.rglob("events.out.tfevents*"))
    if not files:
        raise SystemExit(f"{args.run_dir}: no TensorBoard event files")
    for path in files:
        acc = EventAccumulator(str(path), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in sorted(acc.Tags()["scalars"]):
            if tag.startswith(args.prefix):
                print(tag, " ".join(f"{e.value:.4g}" for e in acc.Scalars(tag)))


if __name__ == "__main__":
    main()
