"""Reading a logger CSV: rows per second of ``read_signal_csv`` (parse + grid fit).

    python bench/csv_read.py            # 10 million rows (the issue's target: <= 10 s)
    python bench/csv_read.py --quick    # 2 million rows (< 60 s); last line: JSON

The file is written the way a logger writes it: ``t,phi,theta`` with the time printed
``%.10e`` and quantised to 1 µs at 48 kS/s, the signals ``%.7e``. Writing it (numpy
``savetxt``) is not timed. Keys: ``rows``, ``megabytes``, ``read_s`` (wall time of
:func:`gyro_ident.offline.csv_input.read_signal_csv`), ``rows_per_s``, ``fitted_rate_hz``,
``max_residual_samples``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gyro_ident.offline.csv_input import read_signal_csv

FS = 48_000.0


def write_file(path: Path, rows: int) -> None:
    """``rows`` samples of a 1 kHz drive, in blocks (bounded memory)."""
    block = 1_000_000
    with path.open("w", encoding="utf-8") as fh:
        fh.write("t,phi,theta\n")
        for a in range(0, rows, block):
            k = np.arange(a, min(a + block, rows))
            t = np.round(k / FS * 1e6) / 1e6
            ph = 2 * np.pi * 1000.0 * t
            data = np.column_stack([t, 5e-3 * np.cos(ph), 1e-4 * np.sin(ph)])
            np.savetxt(fh, data, fmt=("%.10e", "%.7e", "%.7e"), delimiter=",")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 million rows (< 60 s)")
    parser.add_argument("--rows", type=int, default=None, help="number of rows")
    args = parser.parse_args()
    rows = args.rows or (2_000_000 if args.quick else 10_000_000)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.csv"
        write_file(path, rows)
        size = path.stat().st_size
        t0 = time.perf_counter()
        table = read_signal_csv(path)
        elapsed = time.perf_counter() - t0
    result = {"rows": table.rows, "megabytes": round(size / 1e6, 1),
              "read_s": round(elapsed, 3), "rows_per_s": round(table.rows / elapsed),
              "fitted_rate_hz": 1.0 / table.dt,
              "max_residual_samples": round(table.max_residual_samples, 4)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
