# @package data
num_train: 96
num_val: 32
