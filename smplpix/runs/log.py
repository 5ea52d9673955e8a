"""The training log: an append-only CSV, one row per step (or per evaluation)."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any


class CSVLog:
    """Append-only CSV of training rows; columns fixed by the first row written."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def write(self, row: dict[str, Any]) -> None:
        new = not self.path.exists()
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)
            f.flush()
            os.fsync(f.fileno())

    def rows(self) -> list[dict[str, str]]:
        if not self.path.exists():
            return []
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))
