# The embedded synthetic world (default data). See docs/data.md.
defaults:
  - synthetic_schema
  - _self_
