# No corruption.
defaults:
  - clean_schema
  - _self_
