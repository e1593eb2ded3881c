# @package fusion
num_proposals: 50
proposal_channels: 32
proposal_stride: 2
instance_channels: 32
