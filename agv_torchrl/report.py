"""``agv-report SWEEP_DIR``: the paper's Tables 3-4 and Figures 2-3 from a multirun's saved files.

See :mod:`agv_torchrl.analysis.report` for what it reads, writes and how it
decides convergence.
"""

from __future__ import annotations

import argparse
import logging

from agv_torchrl.analysis.report import write_report
from agv_torchrl.analysis.rliable_stats import DEFAULT_REPS, DEFAULT_SEED

log = logging.getLogger("agv_torchrl.report")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="agv-report", description=__doc__.split("\n")[0])
    parser.add_argument("sweep_dir", help="a multirun directory written by agv-train -m")
    parser.add_argument(
        "--window", type=int, default=500, help="moving-average window in episodes (default 500)"
    )
    parser.add_argument(
        "--band",
        type=float,
        default=0.05,
        help="plateau band, a fraction of the range (default 0.05)",
    )
    parser.add_argument(
        "--final-fraction",
        type=float,
        default=0.2,
        help="share of training that defines the plateau (default 0.2)",
    )
    parser.add_argument(
        "--bootstrap-reps",
        type=int,
        default=DEFAULT_REPS,
        help=f"bootstrap resamples of the rliable intervals (default {DEFAULT_REPS})",
    )
    parser.add_argument(
        "--bootstrap-seed",
        type=int,
        default=DEFAULT_SEED,
        help=f"seed of the bootstrap (default {DEFAULT_SEED})",
    )
    parser.add_argument(
        "--no-baselines",
        action="store_true",
        help="warehouse sweeps: leave out the planner and potential-field rows (no simulation)",
    )
    args = parser.parse_args(argv)
    if args.bootstrap_reps < 1:
        parser.error(f"--bootstrap-reps {args.bootstrap_reps}: expected an integer >= 1")
    if not 0 <= args.bootstrap_seed < 2**32:
        parser.error(f"--bootstrap-seed {args.bootstrap_seed}: expected an integer in [0, 2**32)")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        report = write_report(
            args.sweep_dir,
            window=args.window,
            band=args.band,
            final_fraction=args.final_fraction,
            bootstrap_reps=args.bootstrap_reps,
            bootstrap_seed=args.bootstrap_seed,
            baselines=not args.no_baselines,
        )
    except (FileNotFoundError, ValueError) as err:
        parser.exit(2, f"agv-report: error: {err}\n")
    log.info(
        "wrote %s (and table3.csv, table4.csv, figure_*agv.png, rliable.csv, rliable.json, "
        "rliable_*.png, marl_eval.json)",
        report,
    )


if __name__ == "__main__":
    main()
