# @package _global_
# Train on aligned data (the paper's recipe and the benchmark's): the data.augment and fusion
# defaults as they are. augment=misaligned is the robust recipe.
