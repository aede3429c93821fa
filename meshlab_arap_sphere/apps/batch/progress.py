"""Progress of a batch on stderr: files done, failures, time left."""
from __future__ import annotations

import sys
import time


class Progress:
    """Files done, failures, time left; tqdm if installed, else one stderr line.

    Silent when stderr is not a terminal (or ``enabled`` is False).
    """

    def __init__(self, total, total_bytes, enabled):
        self.total, self.total_bytes = total, max(total_bytes, 1)
        self.done = self.failed = self.rejected = 0
        self.done_bytes = 0
        self.start = time.perf_counter()
        self.enabled = enabled and total > 0
        self.bar = None
        if self.enabled:
            try:
                from tqdm import tqdm
                # one time-left estimate: ours, by bytes (meshes differ in size), not
                # tqdm's own by count
                self.bar = tqdm(total=total, unit="mesh", file=sys.stderr, dynamic_ncols=True,
                                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")
            except ImportError:
                self.bar = None
        self._last = 0.0

    def _left(self):
        elapsed = time.perf_counter() - self.start
        if self.done_bytes == 0:
            return "?"
        left = elapsed * (self.total_bytes - self.done_bytes) / self.done_bytes
        m, s = divmod(int(left + 0.5), 60)
        return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"

    def update(self, status, size):
        self.done += 1
        self.done_bytes += size
        self.failed += status == "failed"
        self.rejected += status == "rejected"
        self.refresh(force=True)

    def refresh(self, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 1.0:
            return
        self._last = now
        if self.bar is not None:
            self.bar.n = self.done
            self.bar.set_postfix_str(f"{self.failed} failed, {self.rejected} rejected, "
                                     f"~{self._left()} left", refresh=True)
            return
        sys.stderr.write(f"\r[{self.done}/{self.total}] {self.failed} failed, {self.rejected} "
                         f"rejected, ~{self._left()} left   ")
        sys.stderr.flush()

    def close(self):
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.close()
        else:
            sys.stderr.write("\n")
            sys.stderr.flush()
