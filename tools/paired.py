"""Paired bootstrap difference of two evaluations, per noise setting.

    .venv/bin/python tools/paired.py RUN_A RUN_B                       # B - A, 1000 resamples
    .venv/bin/python tools/paired.py RUN/metrics.json RUN/eval/<date>_<time>/metrics.json
    .venv/bin/python tools/paired.py RUN/metrics.json RUN/metrics.align_edges.json    # eval.align_also=[edges]
    .venv/bin/python tools/paired.py A B --replicates 2000 --seed 1 --json out.json
    .venv/bin/python tools/paired.py A B --pair clean=spatial/graphbev_code   # A's clean vs B's noisy

Each argument is a run directory (its ``metrics.json``) or a metrics file; the per-sample match
tables are read from beside it (``per_sample.npz``, or ``<name>.per_sample.npz`` for an
``out=NAME.json`` copy). ``contrastalign-report`` compares the configurations of sweeps; this
compares any two evaluations, such as a model and the same model under ``fusion.oracle=match``,
which the report cannot tell apart (an evaluation directory is not a training run).

For every setting both evaluations have, on the same val samples (matched by token), it prints
mAP of A, mAP of B, and B - A with its paired 95 % percentile interval: every resample draws the
same samples for both (``evaluation/bootstrap.py``). The interval reflects which samples were
evaluated, not the spread between training runs. ``--pair SA=SB`` (repeatable) compares A's
setting SA with B's setting SB instead, on the same samples: e.g. how much of its clean mAP a model
keeps under a corruption with an alignment stage (A = the model without it, B = with it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from contrastalign.evaluation.bootstrap import bootstrap_map, bootstrap_weights, interval, load_tables


def tables_of(arg: str) -> tuple[Path, dict]:
    p = Path(arg)
    metrics = p / "metrics.json" if p.is_dir() else p
    if not metrics.exists():
        raise SystemExit(f"paired: {metrics} does not exist")
    npz = (
        metrics.with_name("per_sample.npz")
        if metrics.name == "metrics.json"
        else metrics.with_suffix(".per_sample.npz")
    )
    if not npz.exists():
        raise SystemExit(
            f"paired: no per-sample tables beside {metrics} (expected {npz}); evaluations written "
            "before per_sample.npz existed cannot be paired: re-run contrastalign-eval"
        )
    return metrics, load_tables(npz)


def compare(
    a: dict, b: dict, replicates: int, seed: int, pairs: list[tuple[str, str]] | None = None
) -> list[dict]:
    """Rows of B - A per setting both have, or per ``(setting of A, setting of B)`` in ``pairs``."""
    rows = []
    if pairs is None:
        pairs = [(s, s) for s in a if s in b]
    for sa, sb in pairs:
        for name, side, tables in ((sa, "A", a), (sb, "B", b)):
            if name not in tables:
                raise SystemExit(f"paired: {side} has no setting {name!r}; it has {sorted(tables)}")
        setting = sa if sa == sb else f"{sa} -> {sb}"
        ta, tb = a[sa], b[sb]
        order = np.sort(ta.tokens)
        if not np.array_equal(order, np.sort(tb.tokens)):
            rows.append({"setting": setting, "error": "evaluated on different samples"})
            continue
        ta, tb = ta.aligned(order), tb.aligned(order)
        W = bootstrap_weights(len(order), replicates, seed=seed)
        ones = np.ones((1, len(order)), dtype=np.int64)
        ra, rb = bootstrap_map(ta, W), bootstrap_map(tb, W)
        pa, pb = float(bootstrap_map(ta, ones)[0]), float(bootstrap_map(tb, ones)[0])
        lo, hi = interval(rb - ra)
        rows.append(
            {
                "setting": setting,
                "samples": int(len(order)),
                "map_a": pa,
                "map_b": pb,
                "diff": pb - pa,
                "ci95": [lo, hi],
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--replicates", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    ap.add_argument(
        "--pair",
        action="append",
        default=None,
        metavar="SA=SB",
        help="compare A's setting SA with B's setting SB (repeatable), e.g. clean=spatial/graphbev_code",
    )
    args = ap.parse_args(argv)
    pairs = None
    if args.pair:
        bad = [p for p in args.pair if p.count("=") != 1 or "" in p.split("=")]
        if bad:
            raise SystemExit(f"paired: --pair takes SETTING_A=SETTING_B, got {bad}")
        pairs = [tuple(p.split("=")) for p in args.pair]
    ma, ta = tables_of(args.a)
    mb, tb = tables_of(args.b)
    rows = compare(ta, tb, args.replicates, args.seed, pairs)
    if not rows:
        raise SystemExit(f"paired: {ma} and {mb} share no setting")
    print(f"A = {ma}\nB = {mb}\n{args.replicates} paired resamples of the val samples, seed {args.seed}")
    print(f"{'setting':46s} {'n':>5s} {'mAP A':>7s} {'mAP B':>7s} {'B - A':>7s}  95 % interval")
    for r in rows:
        if "error" in r:
            print(f"{r['setting']:46s} {r['error']}")
            continue
        lo, hi = r["ci95"]
        print(
            f"{r['setting']:46s} {r['samples']:5d} {100 * r['map_a']:7.1f} {100 * r['map_b']:7.1f} "
            f"{100 * r['diff']:+7.1f}  [{100 * lo:+.1f}, {100 * hi:+.1f}]"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"a": str(ma), "b": str(mb), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
