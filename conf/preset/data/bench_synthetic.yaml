# @package data
num_train: 800
num_val: 120
# Sweeps reuse one rendered dataset (CONTRASTALIGN_CACHE overrides the location).
cache_dir: ${oc.env:CONTRASTALIGN_CACHE,.cache/synthetic}
