hydra:
  run:
    dir: /work/runs/e2_s100_local_hm
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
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
  mode: RUN
  searchpath: []
  callbacks: {}
  output_subdir: ${ca_output_subdir:}
  overrides:
    hydra:
    - hydra.run.dir=/work/runs/e2_s100_local_hm
    - hydra.mode=RUN
    task:
    - preset=bench
    - data.seed=100
    - data.num_val=600
    - eval.noise=[clean,spatial:graphbev_code,temporal:3]
    - trainer.init_from=/work/runs/s100_pre/0/checkpoints/last.pt
    - trainer.threads=1
    - trainer.progress=false
    - fusion=contrastalign_local
    - data.augment.misalign_prob=0.5
    - data.augment.misalign_mode=graphbev_code
    - data.augment.lag_prob=0.25
    - data.augment.lag_max_s=0.5
    - fusion.camera_dropout=0.2
    - fusion.heatmap_features=true
    - fusion.loss_weight=1.0
  job:
    name: train
    chdir: false
    override_dirname: data.augment.lag_max_s=0.5,data.augment.lag_prob=0.25,data.augment.misalign_mode=graphbev_code,data.augment.misalign_prob=0.5,data.num_val=600,data.seed=100,eval.noise=[clean,spatial:graphbev_code,temporal:3],fusion.camera_dropout=0.2,fusion.heatmap_features=true,fusion.loss_weight=1.0,fusion=contrastalign_local,preset=bench,trainer.init_from=/work/runs/s100_pre/0/checkpoints/last.pt,trainer.progress=false,trainer.threads=1
    id: ???
    num: ???
    config_name: config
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
    - path: ''
      schema: structured
      provider: schema
    output_dir: /work/runs/e2_s100_local_hm
    choices:
      preset: bench
      logger: default
      trainer: default
      noise: clean
      head: transfusion
      fusion: contrastalign_local
      lidar: pillars
      view_transform: depth_lss
      backbone: tiny
      data: synthetic
      preset/fusion: bench_contrastalign_local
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
