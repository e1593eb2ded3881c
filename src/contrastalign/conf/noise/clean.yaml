# No corruption.
defaults:
  - clean_schema
  - _self_
kind: clean
