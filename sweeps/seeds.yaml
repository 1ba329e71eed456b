# @package _global_
# The quick grid repeated over 3 seeds: the report then gives mean +- 95 % interval across seeds and
# marks changes that are not distinguishable from zero. Any other grid repeats the same way:
#   mtlpose-train sweep=paper seed=0,1,2
defaults:
  - quick

tracking:
  experiment_name: seeds

hydra:
  sweeper:
    params:
      seed: 0,1,2
