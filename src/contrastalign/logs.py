"""What the CLIs print, through Python logging, so that a run's log file holds it too.

A Hydra job (``contrastalign-train``) configures logging from ``conf/hydra/job_logging/
contrastalign.yaml``: plain text on the terminal (information on stdout, warnings and errors on
stderr, progress lines on stderr), and every line, timestamped, in ``<run dir>/train.log``.
``contrastalign-eval`` applies the same configuration with its own file (``configure``).

``echo`` is how the library prints: through the ``contrastalign`` loggers when logging is
configured, and with a plain ``print`` otherwise (the library called from a script or a test),
so output never disappears for want of a handler.
"""

from __future__ import annotations

import logging
import logging.config
import sys
from importlib import resources
from pathlib import Path

__all__ = ["BelowWarning", "echo", "configure", "logging_config"]


class BelowWarning(logging.Filter):
    """Passes DEBUG and INFO records only (stdout's share; stderr takes WARNING and above)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno < logging.WARNING


def echo(
    msg: str, level: int = logging.INFO, logger: str = "contrastalign", stream=None, err: bool = False
) -> None:
    """Log ``msg`` where logging is configured; else, or when the caller names a ``stream``,
    print it: to ``stream``, or to stderr for ``err`` or WARNING and up, stdout otherwise."""
    lg = logging.getLogger(logger)
    if stream is None and lg.hasHandlers():
        lg.log(level, msg)
        return
    out = stream if stream is not None else (sys.stderr if err or level >= logging.WARNING else sys.stdout)
    print(msg, file=out, flush=True)


def logging_config(log_file: str | Path) -> dict:
    """The job-logging dict of ``conf/hydra/job_logging/contrastalign.yaml`` writing ``log_file``."""
    from omegaconf import OmegaConf

    text = resources.files("contrastalign.conf").joinpath("hydra/job_logging/contrastalign.yaml").read_text()
    cfg = OmegaConf.create(text)
    cfg.handlers.file.filename = str(log_file)
    return OmegaConf.to_container(cfg, resolve=True)


def configure(log_file: str | Path) -> None:
    """Apply the job logging outside Hydra (``contrastalign-eval``), warnings included."""
    Path(log_file).parent.mkdir(parents=True, exist_ok=True)
    logging.config.dictConfig(logging_config(log_file))
    logging.captureWarnings(True)
