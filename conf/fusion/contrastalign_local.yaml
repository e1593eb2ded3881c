# ContrastAlign-local: ContrastAlign's parts (L-/C-Instance heads, 5-point RoI features, InfoNCE,
# the splat before the ConvFuser) recomposed so that the loss trains exactly what the retrieval
# does: for each LiDAR instance, candidates at offsets of its own box in the camera BEV (plus a
# null), the positive by identity (where the camera branch put the object), soft attention
# with the InfoNCE softmax. docs/methods.md, "ContrastAlign-local".
defaults:
  - contrastalign_local_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
temperature: ${temperature}
