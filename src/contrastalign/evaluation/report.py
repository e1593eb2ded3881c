"""The paper's tables and robustness plots from multirun directories.

Every job directory holds ``metrics.json`` (evaluation/robustness.py) and ``.hydra/overrides.yaml``
(Hydra). A job trained with ``eval.align_also`` also holds ``metrics.align_<option>.json``, the
same model evaluated with ``align=<option>``: it is read as one more run, with that override. Jobs that differ only in their seed overrides (``seed``, ``data.seed``, ``eval.seed``),
in operational ones (threads, progress bars, workers) or in ``eval.noise`` (which settings were
evaluated) are one *configuration*; their numbers are reported as mean +- std over the runs that
have each setting.

Tables (shaped like the ContrastAlign paper's):
- Table 2: clean mAP, noisy mAP and RCE under spatial (``graphbev_code``) and temporal
  (``camera_lag_s3``) misalignment, per configuration;
- robustness curves: mAP per spatial severity (``dong2023_s1..5``) and temporal lag;
- Table 5: clean mAP by lighting (day/night), ego distance (near/middle/far) and size;
- Tables 6-8 (modules, tau, K): noisy (graphbev_code) mAP and NDS with latency where measured;
- differences with 95 % intervals: each configuration against each reference one, the clean and
  noisy mAP differences and the RCE ratios, each with a paired bootstrap interval over the val
  samples (``evaluation/bootstrap.py``), from the runs' ``per_sample.npz``; and the bench
  preset's acceptance (concat against lidar_only) with the same intervals.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "Run",
    "common_overrides",
    "find_runs",
    "group_runs",
    "write_report",
    "BootstrapPanel",
    "differences_table",
    "acceptance_section",
]

SEED_KEYS = ("seed", "data.seed", "eval.seed")
# Overrides that change how a job runs, not what it measures: they neither split groups nor
# appear in labels.
OPERATIONAL_KEYS = (
    "trainer.progress",
    "trainer.threads",
    "trainer.num_workers",
    "trainer.checkpoint_every",
    "eval.num_workers",
    "eval.batch_size",
    "device",
    "logger",
)
# Overrides that choose which evaluations a job runs, not the numbers they give (a setting's
# result depends on the model, the samples and eval.seed only): runs that differ in them are one
# configuration. A run without a setting counts as missing there: a group's mean and std over a
# setting use the runs that have it, and a setting no run has reads "n/a".
SETTING_KEYS = ("eval.noise",)
# A second evaluation of a job's model with another alignment stage (engine/build.py:evaluate):
# metrics.align_<option>.json beside the job's metrics.json.
ALIGN_METRICS = re.compile(r"^metrics\.align_([A-Za-z0-9_]+)\.json$")
SPATIAL_KEY = "graphbev_code"
TEMPORAL_KEY = "camera_lag_s3"


@dataclass
class Run:
    path: Path
    overrides: dict[str, str]
    metrics: dict
    metrics_file: Path | None = None

    def tables(self) -> dict:
        """The per-sample match tables of this run's evaluation (``per_sample.npz`` beside its
        metrics.json), or {} where there are none (runs written before they existed)."""
        from contrastalign.evaluation.bootstrap import load_tables

        if self.metrics_file is None:
            return {}
        name = self.metrics_file.name
        path = (
            self.metrics_file.with_name("per_sample.npz")
            if name == "metrics.json"
            else self.metrics_file.with_suffix(".per_sample.npz")
        )
        return load_tables(path) if path.exists() else {}

    @property
    def config_key(self) -> tuple[tuple[str, str], ...]:
        return tuple(
            sorted(
                (k, v)
                for k, v in self.overrides.items()
                if k not in SEED_KEYS
                and not k.startswith(("hydra", "logger."))
                and k not in OPERATIONAL_KEYS
                and k not in SETTING_KEYS
            )
        )

    @property
    def label(self) -> str:
        key = self.config_key
        return " ".join(f"{k}={v}" for k, v in key) if key else "(defaults)"


def _parse_overrides(path: Path) -> dict[str, str]:
    """``.hydra/overrides.yaml`` is a YAML list of ``key=value`` strings (read with OmegaConf,
    a declared dependency, rather than PyYAML, which only comes with it)."""
    from omegaconf import ListConfig, OmegaConf

    loaded = OmegaConf.load(path)
    items = OmegaConf.to_container(loaded) if isinstance(loaded, ListConfig) else []
    out = {}
    for item in items:
        key, _, value = str(item).partition("=")
        out[key.lstrip("+~")] = value
    return out


def _natural_key(path: Path) -> tuple:
    """Sort key that orders ASCII digit runs by value: a multirun's job ``2`` before job ``10``.
    Other characters, digit-like ones such as ``²`` included, compare as text."""
    # re.split with one capture group alternates text (even positions) and digit runs (odd).
    return tuple(
        (0, int(part), "") if i % 2 else (1, 0, part)
        for i, part in enumerate(re.split(r"([0-9]+)", path.as_posix()))
        if part
    )


def find_runs(dirs: Iterable[str | Path]) -> list[Run]:
    """Every job under ``dirs`` with a metrics.json (its overrides may be empty), in the order
    of ``dirs`` and, within one, in the sweep's job order (job numbers compared as numbers), so
    that the report's rows follow the sweep's parameter order."""
    runs = []
    for d in dirs:
        d = Path(d)
        if not d.exists():
            raise FileNotFoundError(f"report: {d} does not exist")
        for m in sorted(d.rglob("metrics.json"), key=_natural_key):
            # contrastalign-eval outputs sit beside their run: eval/metrics.json (before each
            # evaluation had its own directory) or eval/<date>_<time>/ with its checkpoint.json.
            if m.parent.name == "eval" or (m.parent / "checkpoint.json").exists():
                continue
            ov = m.parent / ".hydra" / "overrides.yaml"
            overrides = _parse_overrides(ov) if ov.exists() else {}
            runs.append(Run(m.parent, overrides, _load_metrics(m), m))
            for extra in sorted(m.parent.iterdir(), key=_natural_key):
                hit = ALIGN_METRICS.match(extra.name)
                if hit:
                    runs.append(
                        Run(m.parent, {**overrides, "align": hit.group(1)}, _load_metrics(extra), extra)
                    )
    if not runs:
        raise FileNotFoundError(f"report: no metrics.json under {', '.join(map(str, dirs))}")
    return runs


def _load_metrics(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"report: {path} is not valid JSON ({e})") from e


def common_overrides(runs: Sequence[Run]) -> tuple[tuple[str, str], ...]:
    """The (key, value) overrides every configuration shares, e.g. a stage-2 sweep's
    ``trainer.init_from``; empty with fewer than two configurations."""
    keys = {r.config_key for r in runs}
    if len(keys) < 2:
        return ()
    return tuple(sorted(set.intersection(*(set(k) for k in keys))))


def group_runs(runs: Sequence[Run]) -> dict[str, list[Run]]:
    """Runs grouped by configuration (every override but seeds and operational ones), labelled
    by what tells the configurations apart: overrides common to all are left out of labels."""
    groups: dict[tuple, list[Run]] = defaultdict(list)
    for r in runs:
        groups[r.config_key].append(r)
    common = set(common_overrides(runs))

    def label(key: tuple[tuple[str, str], ...]) -> str:
        own = [f"{k}={v}" for k, v in key if (k, v) not in common]
        return " ".join(own) if own else "(defaults)"

    return {label(k): g for k, g in groups.items()}


# ----------------------------------------------------------------------------- values
def _get(metrics: dict, path: Sequence[str]):
    x = metrics
    for p in path:
        if not isinstance(x, dict) or p not in x:
            return math.nan
        x = x[p]
    return float(x) if isinstance(x, (int, float)) else math.nan


@dataclass
class Stat:
    values: list[float] = field(default_factory=list)

    @property
    def mean(self) -> float:
        v = [x for x in self.values if not math.isnan(x)]
        return float(np.mean(v)) if v else math.nan

    @property
    def std(self) -> float:
        v = [x for x in self.values if not math.isnan(x)]
        return float(np.std(v, ddof=1)) if len(v) > 1 else math.nan

    def fmt(self, scale: float = 100.0, digits: int = 1) -> str:
        if math.isnan(self.mean):
            return "n/a"
        s = f"{self.mean * scale:.{digits}f}"
        if not math.isnan(self.std):
            s += f" ± {self.std * scale:.{digits}f}"
        return s


def _nanmean(xs: Sequence[float]) -> float:
    v = [x for x in xs if not math.isnan(x)]
    return float(np.mean(v)) if v else math.nan


def _stat(group: list[Run], path: Sequence[str]) -> Stat:
    return Stat([_get(r.metrics, path) for r in group])


# ----------------------------------------------------------------------------- tables
def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def table2(groups: dict[str, list[Run]]) -> str:
    header = [
        "configuration",
        "runs",
        "mAP clean",
        f"mAP spatial ({SPATIAL_KEY})",
        f"mAP temporal ({TEMPORAL_KEY})",
        "RCE spatial %",
        "RCE temporal %",
        "NDS clean",
    ]
    rows = []
    for label, g in groups.items():
        rows.append(
            [
                label,
                str(len(g)),
                _stat(g, ["clean", "mAP"]).fmt(),
                _stat(g, ["spatial", SPATIAL_KEY, "mAP"]).fmt(),
                _stat(g, ["temporal", TEMPORAL_KEY, "mAP"]).fmt(),
                _stat(g, ["RCE", "spatial", SPATIAL_KEY]).fmt(),
                _stat(g, ["RCE", "temporal", TEMPORAL_KEY]).fmt(),
                _stat(g, ["clean", "NDS"]).fmt(),
            ]
        )
    return _table(header, rows)


def curves_table(groups: dict[str, list[Run]], kind: str, names: list[str], title: list[str]) -> str:
    header = ["configuration", "clean", *title, "mean RCE %"]
    rows = []
    for label, g in groups.items():
        rows.append(
            [label, _stat(g, ["clean", "mAP"]).fmt()]
            + [_stat(g, [kind, n, "mAP"]).fmt() for n in names]
            # Over the table's own columns (the metrics' "mean" also counts, e.g., the LiDAR lag).
            + [Stat([_nanmean([_get(r.metrics, ["RCE", kind, n]) for n in names]) for r in g]).fmt()]
        )
    return _table(header, rows)


def table5(groups: dict[str, list[Run]]) -> str:
    cols = [
        ("lighting", "day"),
        ("lighting", "night"),
        ("distance", "near"),
        ("distance", "middle"),
        ("distance", "far"),
        ("size", "small"),
        ("size", "moderate"),
        ("size", "large"),
    ]
    header = ["configuration", "Day", "Night", "Near", "Middle", "Far", "Small", "Moderate", "Large"]
    rows = [
        [label] + [_stat(g, ["clean", "breakdown", a, b]).fmt() for a, b in cols]
        for label, g in groups.items()
    ]
    return _table(header, rows)


def ablation_table(groups: dict[str, list[Run]], setting: str = SPATIAL_KEY) -> str:
    header = ["configuration", f"mAP ({setting})", f"NDS ({setting})", "mAP clean", "latency ms/sample"]
    rows = []
    for label, g in groups.items():
        rows.append(
            [
                label,
                _stat(g, ["spatial", setting, "mAP"]).fmt(),
                _stat(g, ["spatial", setting, "NDS"]).fmt(),
                _stat(g, ["clean", "mAP"]).fmt(),
                _stat(g, ["run", "latency_ms"]).fmt(1.0, 0),
            ]
        )
    return _table(header, rows)


# ----------------------------------------------------------------------------- intervals
NOISY = (("spatial", SPATIAL_KEY), ("temporal", TEMPORAL_KEY))


class BootstrapPanel:
    """mAP replicates of every configuration under every setting, on one shared set of paired
    resamples of the val samples (the same draws for every run, by sample token).

    A configuration's replicate is the mean over its runs (training seeds) of each run's mAP on
    the resample; a configuration whose runs lack a setting's table, or were evaluated on other
    samples, has none there (its intervals read "n/a").
    """

    def __init__(self, groups: dict[str, list[Run]], replicates: int = 1000, seed: int = 0):
        from contrastalign.evaluation.bootstrap import bootstrap_map, bootstrap_weights

        self.replicates = int(replicates)
        tables = {label: [r.tables() for r in g] for label, g in groups.items()}
        self.values: dict[tuple[str, str], np.ndarray] = {}
        self.points: dict[tuple[str, str], float] = {}
        settings = ["clean"] + [f"{k}/{n}" for k, n in NOISY]
        for setting in settings:
            ref_tokens = next((t[setting].tokens for ts in tables.values() for t in ts if setting in t), None)
            if ref_tokens is None:
                continue
            order = np.sort(ref_tokens)
            W = bootstrap_weights(len(order), self.replicates, seed=seed)
            ones = np.ones((1, len(order)), dtype=np.int64)
            for label, ts in tables.items():
                if not ts or any(setting not in t for t in ts):
                    continue
                try:
                    aligned = [t[setting].aligned(order) for t in ts]
                except ValueError:
                    continue  # evaluated on other samples: not pairable
                self.values[(label, setting)] = np.mean([bootstrap_map(a, W) for a in aligned], axis=0)
                self.points[(label, setting)] = float(np.mean([bootstrap_map(a, ones)[0] for a in aligned]))

    def get(self, label: str, setting: str) -> tuple[float, np.ndarray] | None:
        key = (label, setting)
        return (self.points[key], self.values[key]) if key in self.values else None


def _ci(point: float, reps: np.ndarray, scale: float = 100.0, digits: int = 1, signed: bool = True) -> str:
    from contrastalign.evaluation.bootstrap import interval

    lo, hi = interval(reps)
    if math.isnan(point) or math.isnan(lo):
        return "n/a"
    f = f"{{:{'+' if signed else ''}.{digits}f}}"
    return f"{f.format(point * scale)} [{f.format(lo * scale)}, {f.format(hi * scale)}]"


def _ratio_ci(point: float, reps: np.ndarray) -> str:
    from contrastalign.evaluation.bootstrap import interval

    lo, hi = interval(reps)
    if not np.isfinite(point) or math.isnan(lo):
        return "n/a"
    return f"{point:.2f} [{lo:.2f}, {hi:.2f}]"


def _rce(clean, noisy):
    with np.errstate(divide="ignore", invalid="ignore"):
        return (clean - noisy) / clean


def differences_table(panel: BootstrapPanel, labels: Sequence[str], reference: str) -> str:
    """Each configuration minus ``reference``: mAP differences (points) clean and under each noisy
    setting, and the ratio of RCEs, with paired 95 % bootstrap intervals."""
    header = [
        "configuration",
        "Δ mAP clean",
        f"Δ mAP {SPATIAL_KEY}",
        f"Δ mAP {TEMPORAL_KEY}",
        f"RCE ratio {SPATIAL_KEY}",
        f"RCE ratio {TEMPORAL_KEY}",
    ]
    rows = []
    ref_clean = panel.get(reference, "clean")
    for label in labels:
        if label == reference:
            continue
        row = [label]
        mine_clean = panel.get(label, "clean")
        for setting in ["clean"] + [f"{k}/{n}" for k, n in NOISY]:
            a, b = panel.get(label, setting), panel.get(reference, setting)
            row.append("n/a" if a is None or b is None else _ci(a[0] - b[0], a[1] - b[1]))
        for kind, name in NOISY:
            setting = f"{kind}/{name}"
            a, b = panel.get(label, setting), panel.get(reference, setting)
            if a is None or b is None or mine_clean is None or ref_clean is None:
                row.append("n/a")
                continue
            # A reference that loses nothing (lidar_only under a camera error: RCE exactly 0) has
            # no ratio: the point is inf or NaN and reads "n/a".
            with np.errstate(divide="ignore", invalid="ignore"):
                point = np.float64(_rce(mine_clean[0], a[0])) / np.float64(_rce(ref_clean[0], b[0]))
                reps = _rce(mine_clean[1], a[1]) / _rce(ref_clean[1], b[1])
            row.append(_ratio_ci(float(point), reps))
        rows.append(row)
    return _table(header, rows)


def drops_table(panel: BootstrapPanel, labels: Sequence[str]) -> str:
    """Each configuration's own loss under each noisy setting (clean minus noisy, points) and its
    RCE, with paired 95 % bootstrap intervals (the same resample clean and noisy)."""
    header = [
        "configuration",
        "mAP clean",
        *[f"loss {n}" for _, n in NOISY],
        *[f"RCE {n} %" for _, n in NOISY],
    ]
    rows = []
    for label in labels:
        clean = panel.get(label, "clean")
        if clean is None:
            continue
        row = [label, _ci(clean[0], clean[1], signed=False)]
        noisy = [panel.get(label, f"{k}/{n}") for k, n in NOISY]
        row += ["n/a" if x is None else _ci(clean[0] - x[0], clean[1] - x[1]) for x in noisy]
        row += [
            "n/a" if x is None else _ci(_rce(clean[0], x[0]), _rce(clean[1], x[1]), signed=False)
            for x in noisy
        ]
        rows.append(row)
    return _table(header, rows)


def acceptance_section(panel: BootstrapPanel, lidar_label: str, concat_label: str) -> str:
    """The bench preset's acceptance: (a) concat - lidar_only clean, interval above 0; (b) concat's
    loss under graphbev_code, interval above 0 and at least half of (a) (the interval of
    loss - gain / 2 above 0)."""
    lid, cat = panel.get(lidar_label, "clean"), panel.get(concat_label, "clean")
    noisy = panel.get(concat_label, f"spatial/{SPATIAL_KEY}")
    if lid is None or cat is None or noisy is None:
        return (
            "n/a: the runs lack the per-sample tables of lidar_only and concat, clean and under graphbev_code"
        )
    from contrastalign.evaluation.bootstrap import interval

    gain, gain_r = cat[0] - lid[0], cat[1] - lid[1]
    loss, loss_r = cat[0] - noisy[0], cat[1] - noisy[1]
    half, half_r = loss - gain / 2, loss_r - gain_r / 2

    def holds(reps):
        return "holds" if interval(reps)[0] > 0 else "fails"

    return "\n".join(
        [
            f"- (a) concat − lidar_only, clean: {_ci(gain, gain_r)} points: **{holds(gain_r)}** (interval above 0).",
            f"- (b) concat's loss under {SPATIAL_KEY}: {_ci(loss, loss_r)} points: **{holds(loss_r)}** (interval "
            f"above 0); loss − gain / 2: {_ci(half, half_r)}: **{holds(half_r)}** (at least half the clean gain).",
        ]
    )


def _find_label(groups: dict[str, list[Run]], fusion: str) -> str | None:
    """The configuration whose runs override ``fusion=<fusion>`` and nothing else that tells
    configurations apart, if exactly one such exists."""
    hits = [lb for lb, g in groups.items() if g[0].overrides.get("fusion") == fusion]
    plain = [lb for lb in hits if lb == f"fusion={fusion}"]
    return (plain or hits or [None])[0]


# ----------------------------------------------------------------------------- plots
def _plots(groups: dict[str, list[Run]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    sev = [f"dong2023_s{s}" for s in range(1, 6)]
    lags = [f"camera_lag_s{s}" for s in range(1, 6)]
    for kind, names, xlabel, fname in (
        ("spatial", sev, "spatial severity (dong2023)", "map_vs_spatial.png"),
        ("temporal", lags, "camera lag (s)", "map_vs_temporal.png"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        xs = [0] + list(range(1, 6)) if kind == "spatial" else [0.0] + [0.1 * s for s in range(1, 6)]
        drawn = False
        for label, g in groups.items():
            ys = [_stat(g, ["clean", "mAP"]).mean] + [_stat(g, [kind, n, "mAP"]).mean for n in names]
            if all(math.isnan(y) for y in ys[1:]):
                continue
            ax.plot(xs, [100 * y for y in ys], marker="o", label=label)
            drawn = True
        if drawn:
            ax.set_xlabel(xlabel)
            ax.set_ylabel("mAP (%)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            fig.tight_layout()
            fig.savefig(out / fname, dpi=120)
            paths.append(out / fname)
        plt.close(fig)
    labels = list(groups)
    sp = [_stat(groups[lb], ["RCE", "spatial", SPATIAL_KEY]).mean for lb in labels]
    tp = [_stat(groups[lb], ["RCE", "temporal", TEMPORAL_KEY]).mean for lb in labels]
    if not all(math.isnan(v) for v in sp + tp):
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(labels)), 4))
        x = np.arange(len(labels))
        ax.bar(x - 0.2, [100 * v for v in sp], 0.4, label=f"spatial ({SPATIAL_KEY})")
        ax.bar(x + 0.2, [100 * v for v in tp], 0.4, label=f"temporal ({TEMPORAL_KEY})")
        ax.set_xticks(x, labels, rotation=20, ha="right", fontsize=7)
        ax.set_ylabel("RCE (%)")
        ax.legend()
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "rce.png", dpi=120)
        paths.append(out / "rce.png")
        plt.close(fig)
    return paths


# ----------------------------------------------------------------------------- entry
CSV_FIELDS = [
    ("mAP_clean", ["clean", "mAP"]),
    ("NDS_clean", ["clean", "NDS"]),
    *[(f"mAP_dong2023_s{s}", ["spatial", f"dong2023_s{s}", "mAP"]) for s in range(1, 6)],
    ("mAP_graphbev_code", ["spatial", "graphbev_code", "mAP"]),
    *[(f"mAP_camera_lag_s{s}", ["temporal", f"camera_lag_s{s}", "mAP"]) for s in range(1, 6)],
    ("mAP_lidar_lag_s3", ["temporal", "lidar_lag_s3", "mAP"]),
    ("RCE_graphbev_code", ["RCE", "spatial", "graphbev_code"]),
    ("RCE_spatial_mean", ["RCE", "spatial", "mean"]),
    ("RCE_camera_lag_s3", ["RCE", "temporal", "camera_lag_s3"]),
    ("RCE_temporal_mean", ["RCE", "temporal", "mean"]),
    ("latency_ms", ["run", "latency_ms"]),
    ("train_seconds", ["run", "train_seconds"]),
]


def write_report(
    dirs: Sequence[str | Path],
    out_dir: str | Path | None = None,
    reference: str | Sequence[str] | None = None,
    replicates: int = 1000,
    seed: int = 0,
) -> Path:
    """Write report.md, report.csv and the PNG plots; returns the report.md path.

    ``reference``: the configuration label (or labels, one differences table each) the
    differences are taken against (default: the ``fusion=concat`` one if any, else the first);
    ``replicates``/``seed``: the bootstrap's."""
    runs = find_runs(dirs)
    out = Path(out_dir) if out_dir is not None else Path(dirs[0])
    out.mkdir(parents=True, exist_ok=True)
    groups = group_runs(runs)
    with open(out / "report.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "configuration", *[k for k, _ in CSV_FIELDS]])
        for r in runs:
            w.writerow([str(r.path), r.label, *[_get(r.metrics, p) for _, p in CSV_FIELDS]])
    plots = _plots(groups, out)
    sev = [f"dong2023_s{s}" for s in range(1, 6)]
    lags = [f"camera_lag_s{s}" for s in range(1, 6)]
    parts = [
        "# Report",
        f"{len(runs)} runs in {len(groups)} configurations, from: {', '.join(map(str, dirs))}. "
        "Numbers are percent; mean ± std over runs that differ only in their seeds (or in operational "
        "settings and eval.noise), each setting over the runs that evaluated it."
        + (
            " Common to every run, and left out of the labels: "
            + ", ".join(f"`{k}={v}`" for k, v in common_overrides(runs))
            + "."
            if common_overrides(runs)
            else ""
        ),
        "## Noisy misalignment (paper Table 2)",
        table2(groups),
        "## mAP by spatial severity (dong2023)",
        curves_table(groups, "spatial", sev, [f"s{s}" for s in range(1, 6)]),
        "## mAP by temporal lag (camera)",
        curves_table(groups, "temporal", lags, [f"{0.1 * s:.1f} s" for s in range(1, 6)]),
        "## Lighting, distance and size, clean (paper Table 5)",
        table5(groups),
        f"## Ablations under {SPATIAL_KEY} (paper Tables 6-8)",
        ablation_table(groups),
    ]
    panel = BootstrapPanel(groups, replicates, seed)
    if panel.values:
        labels = list(groups)
        if reference is None:
            refs = [_find_label(groups, "concat") or labels[0]]
        else:
            refs = [reference] if isinstance(reference, str) else list(reference)
        unknown = [r for r in refs if r not in groups]
        if unknown:
            raise ValueError(
                f"report: --reference {', '.join(map(repr, unknown))} is not a configuration; choose from {labels}"
            )
        if len(set(refs)) < len(refs):
            raise ValueError(f"report: --reference names a configuration twice ({refs})")
        note = (
            f"Paired bootstrap over the val samples ({panel.replicates} resamples, the same draws for every "
            "run; a configuration's value is the mean over its runs): 95 % intervals in brackets. They cover "
            "which samples were evaluated, not the spread between training runs (the std above)."
        )
        parts += [
            "## Loss under misalignment, with 95 % intervals",
            note,
            drops_table(panel, labels),
        ]
        for ref in refs:
            parts += [
                f"## Differences against {ref}, with 95 % intervals",
                differences_table(panel, labels, ref),
            ]
        lid, cat = _find_label(groups, "lidar_only"), _find_label(groups, "concat")
        if lid and cat:
            parts += [
                "## The bench preset's acceptance (concat against lidar_only)",
                acceptance_section(panel, lid, cat),
            ]
    if plots:
        parts.append("## Plots\n" + "\n".join(f"![{p.stem}]({p.name})" for p in plots))
    path = out / "report.md"
    path.write_text("\n\n".join(parts) + "\n")
    return path
