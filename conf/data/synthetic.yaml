# The embedded synthetic world (default data). See docs/data.md, "The synthetic world".
# Every knob and its default (the tuned value) is in config/world.py (WorldConfig, one ClassSpec
# per class); override from the command line or a preset, e.g.
#   data.world.night_fraction=0.3 data.world.classes.car.frequency=0.3 data.cache_dir=.cache/synthetic
defaults:
  - synthetic_schema
  - _self_

image_height: ${image.height}  # rendered / loaded image size = the model input size
image_width: ${image.width}
