# @package fusion
num_proposals: 50
proposal_channels: 32
proposal_stride: 2
embed_dim: 64
embed_hidden: 128
instance_channels: 32
