"""Plain-text table of a metrics.json dict (what the CLIs print)."""

from __future__ import annotations

import math

__all__ = ["format_metrics_table", "format_class_table"]


def _f(x, pct=True):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "  n/a"
    return f"{100 * x:5.1f}" if pct else f"{x:5.3f}"


def format_metrics_table(metrics: dict) -> str:
    """One row per setting: mAP, NDS (percent) and RCE (percent) against clean."""
    rows = [("setting", "mAP", "NDS", "RCE")]
    clean = metrics.get("clean")
    if clean:
        rows.append(("clean", _f(clean["mAP"]), _f(clean["NDS"]), "    -"))
    for kind in ("spatial", "temporal"):
        for name, entry in metrics.get(kind, {}).items():
            rows.append(
                (f"{kind}/{name}", _f(entry["mAP"]), _f(entry["NDS"]), _f(metrics["RCE"][kind].get(name)))
            )
        mean = metrics.get("RCE", {}).get(kind, {}).get("mean")
        if mean is not None:
            rows.append((f"{kind}/mean RCE", "", "", _f(mean)))
    for name in metrics.get("skipped", {}):
        rows.append((f"{name} (skipped)", "", "", ""))
    w = max(len(r[0]) for r in rows)
    lines = [f"{r[0]:<{w}}  {r[1]:>5}  {r[2]:>5}  {r[3]:>5}" for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def format_class_table(entry: dict) -> str:
    """One row per class of one setting's entry (``metrics["clean"]``): AP and the five TP
    errors (AP in percent, errors as they are), then the number of evaluated GT boxes."""
    cols = ("AP", "ATE", "ASE", "AOE", "AVE", "AAE")
    rows = [("class", *cols, "GT")]
    for name, c in entry["per_class"].items():
        rows.append((name, _f(c["AP"]), *(_f(c[k], pct=False) for k in cols[1:]), str(c["num_gt"])))
    w = max(len(r[0]) for r in rows)
    lines = [f"{r[0]:<{w}}  " + "  ".join(f"{v:>5}" for v in r[1:]) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
