"""`make bench`: every benchmark, one after another (never two heavy jobs at once on 2 cores)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import record_arg, use_record  # noqa: E402

BENCHES = ["bench_data", "bench_model", "bench_train", "bench_eval", "bench_sampling", "bench_mobile"]

if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("benches", nargs="*", choices=BENCHES, metavar="BENCH",
                    help=f"the benchmarks to run, of {', '.join(BENCHES)} (default: all)")
    record_arg(ap)
    args = ap.parse_args()
    use_record(args)
    wanted = args.benches or BENCHES
    for name in wanted:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        print(f"## {name}", flush=True)
        common.BENCH = name
        mod.main()
