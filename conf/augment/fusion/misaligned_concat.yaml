# @package fusion
# augment=misaligned: drop the camera BEV of a training sample with this probability, so the
# fuser learns to fall back on the LiDAR BEV when the camera's is misplaced (conf/augment/misaligned.yaml).
camera_dropout: 0.2
