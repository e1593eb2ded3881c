"""``contrastalign-matches``: what an instance fusion's retrieval does under each noise setting.

    contrastalign-matches checkpoint=RUN/checkpoints/last.pt
    contrastalign-matches checkpoint=PATH 'eval.noise=[clean,spatial:graphbev_code,temporal:3]' out=m.json

Runs the checkpoint over the split (default val) once per setting of ``eval.noise`` (default:
clean, ``spatial:graphbev_code`` and ``temporal:3``, the issue's two target settings) and prints,
per setting, the statistics of ``evaluation/matches.py``: proposal recall of each branch, how
many LiDAR proposals found a camera match, how far away, whether it was simply the nearest
camera proposal, whether the candidates held the object's camera counterpart, and whether the
match is on the same object (``fusion=contrastalign`` or ``contrastalign_local``). ``checkpoint``,
``out``, ``run_dir``, ``split`` and ``radius`` (metres, default 2) are this tool's arguments;
every other argument is a Hydra override, as for ``contrastalign-eval``.

Like ``contrastalign-eval``, each call writes a new directory (``<run>/eval/<date>_<time>/``, or
``run_dir=DIR``) that no later call reuses: ``matches.json`` with the record of what ran
(``config.yaml``, ``overrides.yaml``, ``checkpoint.json``). ``out=PATH`` writes a copy of
``matches.json`` there too.
"""

from __future__ import annotations

import sys

from contrastalign.cli import tool_args
from contrastalign.config.compose import ConfigError

OWN_ARGS = {"checkpoint": None, "out": None, "run_dir": None, "split": "val", "radius": "2.0"}
PROG = "contrastalign-matches"


def main(argv: list[str] | None = None) -> int:
    parsed = tool_args(argv, __doc__, OWN_ARGS, PROG, required="checkpoint")
    if isinstance(parsed, int):
        return parsed
    own, overrides = parsed
    from contrastalign.engine.checkpoint import CheckpointError
    from contrastalign.engine.eval_job import match_statistics
    from contrastalign.evaluation.matches import format_match_table

    try:
        radius = float(own["radius"])
        stats, record_dir = match_statistics(
            own["checkpoint"], overrides, own["out"], own["split"], radius, own["run_dir"]
        )
    except (ConfigError, CheckpointError, OSError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    print(format_match_table(stats))
    print(f"\nmatch statistics: {record_dir / 'matches.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
