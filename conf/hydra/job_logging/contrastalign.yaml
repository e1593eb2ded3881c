# Python logging of a contrastalign-train job (Hydra's job logging; contrastalign/logs.py).
# What the run prints goes to the terminal as plain text, as print() would (information on
# stdout, warnings and errors on stderr, progress lines on stderr) and, with a timestamp, to
# <run dir>/<job name>.log (train.log). contrastalign-eval uses the same handlers (logs.py).
version: 1
formatters:
  plain:
    format: '%(message)s'
  timed:
    format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
filters:
  below_warning:
    (): contrastalign.logs.BelowWarning
handlers:
  stdout:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stdout
    filters: [below_warning]
  stderr:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stderr
    level: WARNING
  progress:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stderr
  file:
    class: logging.FileHandler
    formatter: timed
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
loggers:
  contrastalign.progress:
    level: INFO
    handlers: [progress, file]
    propagate: false
root:
  level: INFO
  handlers: [stdout, stderr, file]
disable_existing_loggers: false
