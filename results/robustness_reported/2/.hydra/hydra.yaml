hydra:
  run:
    dir: outputs/${ca_run_id:}
  sweep:
    dir: /work/runs/rob_s0_b
    subdir: ${hydra.job.num}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      fusion: lidar_only,concat,graphbev,contrastalign
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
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
        filters:
        - below_warning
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
        handlers:
        - progress
        - file
        propagate: false
    root:
      level: INFO
      handlers:
      - stdout
      - stderr
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath:
  - pkg://contrastalign.conf
  callbacks: {}
  output_subdir: ${ca_output_subdir:}
  overrides:
    hydra:
    - hydra.sweep.dir=/work/runs/rob_s0_b
    task:
    - fusion=contrastalign
    - trainer.init_from=/work/runs/s0_pre/0/checkpoints/last.pt
    - trainer.threads=1
    - trainer.progress=False
  job:
    name: train
    chdir: false
    override_dirname: fusion=contrastalign,trainer.init_from=/work/runs/s0_pre/0/checkpoints/last.pt,trainer.progress=False,trainer.threads=1
    id: '0'
    num: 0
    config_name: robustness
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: contrastalign.conf
      schema: pkg
      provider: main
    - path: /work/main/sweeps
      schema: file
      provider: command-line
    - path: contrastalign.conf
      schema: pkg
      provider: hydra.searchpath in main
    - path: ''
      schema: structured
      provider: schema
    output_dir: /work/runs/rob_s0_b/0
    choices:
      augment: none
      preset: bench
      logger: default
      trainer: default
      noise: clean
      align: none
      head: transfusion
      fusion: contrastalign
      lidar: pillars
      view_transform: depth_lss
      backbone: tiny
      data: synthetic
      augment/fusion: none_contrastalign
      preset/fusion: bench_contrastalign
      preset/head: bench_transfusion
      preset/data: bench_synthetic
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: contrastalign
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: basic
      hydra/output: default
  verbose: false
