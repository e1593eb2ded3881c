"""``contrastalign-report DIR [DIR ...] [--out OUT]``: the paper's tables and plots from sweeps.

Reads every job's ``metrics.json`` and ``.hydra/overrides.yaml`` under the given multirun
directories and writes ``report.md``, ``report.csv`` and PNG plots (mAP against spatial severity
and temporal lag, RCE bars) into OUT (default: the first DIR). Where the runs wrote their
``per_sample.npz``, the report adds paired bootstrap 95 % intervals on every mAP difference, loss
and RCE ratio, against each ``--reference`` (repeatable; default: the ``fusion=concat``
configuration). A job's ``metrics.align_<option>.json`` (``eval.align_also``) is one more
configuration, labelled with ``align=<option>``:

    contrastalign-report multirun/alignment --reference alignment_job=lidar_only --reference alignment_job=concat_misaligned
"""

from __future__ import annotations

import argparse
import sys

from contrastalign.evaluation.report import write_report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="contrastalign-report", description=__doc__.split("\n\n")[0])
    p.add_argument("dirs", nargs="+", help="multirun (or run) directories")
    p.add_argument("--out", default=None, help="output directory (default: the first DIR)")
    p.add_argument(
        "--reference",
        action="append",
        default=None,
        help="configuration label to take differences against; repeat it for one table per reference "
        "(default: fusion=concat)",
    )
    p.add_argument("--replicates", type=int, default=1000, help="bootstrap resamples (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap draws")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        path = write_report(args.dirs, args.out, args.reference, args.replicates, args.seed)
    except (FileNotFoundError, ValueError) as e:
        print(f"contrastalign-report: error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {path} (and report.csv, plots) in {path.parent}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
