# No alignment: the model uses the calibration it is told (every result before align= existed).
defaults:
  - none_schema
  - _self_
