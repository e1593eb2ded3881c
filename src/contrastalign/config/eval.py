"""Schema of the top-level ``eval`` node (no group: the final evaluation and ``contrastalign-eval``)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class EvalConfig:
    """The final evaluation after training (and ``contrastalign-eval``): one metrics entry per
    noise setting (grammar in data/misalign.py:parse_noise)."""

    noise: list[str] = field(default_factory=lambda: ["clean", "spatial:dong2023:3", "temporal:3"])
    batch_size: int = 2
    num_workers: int = 1
    max_samples: int | None = None
    # Evaluate samples [first_sample, first_sample + max_samples) of the split. With a larger
    # data.num_val, e.g. num_val=240 first_sample=120, a held-apart slice of the same world for
    # tuning inference knobs (the first num_val samples do not change with num_val).
    first_sample: int = 0
    seed: int = 0  # seed of the noise draws (the same for every model)
    breakdown: bool = True
    # After training: evaluate the final model again under each of these ``align/`` options (their
    # defaults, in place of the run's ``align``), on the same settings and samples, into
    # ``metrics.align_<option>.json`` and its per-sample tables beside ``metrics.json``
    # (engine/build.py:evaluate; contrastalign-report reads them as the run with align=<option>).
    align_also: list[str] = field(default_factory=list)
