"""Run logs: TensorBoard (when installed), a CSV of the key numbers, progress lines with rate and ETA."""

from __future__ import annotations

import csv
import time
from pathlib import Path


class RunLog:
    def __init__(self, run_dir: Path, total: int, start_done: int = 0):
        run_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = run_dir / "progress.csv"
        self._fields: list[str] | None = None
        if self.csv_path.exists():
            with open(self.csv_path, newline="") as f:
                header, *rows = list(csv.reader(f)) or [None]
            self._fields = header
            # A run resumes from its last checkpoint; rows logged after it belong to iterations whose
            # training was lost, and would repeat sample counts and inflate the summed wall time.
            kept = [r for r in rows if r and float(r[0]) <= start_done]
            if len(kept) < len(rows):
                with open(self.csv_path, "w", newline="") as f:
                    csv.writer(f).writerows([header, *kept])
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tb"))
        except ImportError:  # tensorboard is an optional extra
            self.tb = None
        self.total, self.start_done = total, start_done
        self.t0 = time.time()

    def write(self, step: int, row: dict[str, float]) -> None:
        if self.tb is not None:
            for k, v in row.items():
                self.tb.add_scalar(k, v, step)
        new = sorted(set(row) - set(self._fields or []))
        if self._fields is None or new:
            # A key seen for the first time (e.g. the first finished episode): widen the header.
            rows = list(csv.DictReader(open(self.csv_path))) if self._fields else []
            self._fields = ["samples", *sorted(set(self._fields or []) - {"samples"} | set(row))]
            with open(self.csv_path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self._fields)
                w.writeheader()
                w.writerows(rows)
        with open(self.csv_path, "a", newline="") as f:
            csv.writer(f).writerow([step] + [row.get(k, "") for k in self._fields[1:]])

    def progress(self, done: int, extra: str = "") -> str:
        el = time.time() - self.t0
        rate = (done - self.start_done) / max(el, 1e-9)
        eta = max(0.0, self.total - done) / max(rate, 1e-9)
        line = (f"{done / 1e6:7.2f}M / {self.total / 1e6:.1f}M samples | {rate:6.0f} samples/s | "
                f"ETA {int(eta // 3600)}:{int(eta % 3600 // 60):02d}:{int(eta % 60):02d} | {extra}")  # fmt: skip
        print(line, flush=True)
        return line

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
