# @package data
# preset=nuscenes with data=nuscenes: BEVFusion's LiDAR input, the keyframe plus 9 past sweeps
# (mmdet3d LoadPointsFromMultiSweeps(sweeps_num=9)), moved into the keyframe's frame
# (docs/data.md, "Points and sweeps").
num_sweeps: 9
