"""Record a replay set of per-step QPs and save it (``.npz``, see ``ptzcbf_bench.bench.replay``).

Usage::

    python benchmarks/make_replay.py --small benchmarks/data/acc_seed_small.npz   # the shipped set
    python benchmarks/make_replay.py --scenario acc_seed_4_2 [--solver quadprog] [--set v_f0=30] OUT.npz

``ptzcbf-bench bench --replay acc_seed_4_2 --save-replay OUT.npz`` records the same way.
"""

from __future__ import annotations

import argparse
import os

from ptzcbf_bench.bench.replay import acc_seed_small, record, save_replay
from ptzcbf_bench.model.scenario import parse_set


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="output .npz file")
    ap.add_argument("--small", action="store_true", help="the shipped ACC selection (acc_seed_small)")
    ap.add_argument("--scenario", default="acc_seed_4_2")
    ap.add_argument("--method", default="pt_zcbf")
    ap.add_argument("--solver", default="quadprog", help="solver driving the closed loop")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    if args.small:
        rs = acc_seed_small()
    else:
        rs = record(
            args.scenario,
            method=args.method,
            solver=args.solver,
            profile=args.profile,
            overrides=parse_set(args.sets) or None,
        )
    save_replay(rs, args.out)
    print(f"wrote {args.out}: {len(rs)} QPs, {os.path.getsize(args.out) / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
